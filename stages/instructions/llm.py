"""The optional LLM backend: an OpenAI-compatible chat-completions client with an on-disk cache.

The paper asks Qwen for instructions from (affordance, object class). A reply is cached under
sha256(model, prompt) before it is checked, so a rerun sends nothing and gets the same text; only
transport failures (timeout, connection refused, HTTP errors) are not cached, so they are retried on
the next run.
"""
from __future__ import annotations

import hashlib
import json
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path

from schemas.taxonomy import AFFORDANCES, NO_GRASP, NULL
from stages.instructions import templates

SYSTEM = ("You write short, natural instructions that tell a person's right hand how to interact with an "
          "object. Reply with a JSON list of strings and nothing else.")

MEANINGS = {
    "Handle-grasp": "grip the part like a handle", "Press": "press the part with the fingers",
    "Lift": "lift the object or the part up", "Wrap-grasp": "wrap the whole hand around the part",
    "Twist": "twist or turn the part", "Support": "support the object from below with the palm",
    "Pull": "pull the part towards you", "Lever": "move the part like a lever",
    "Null": "touch the part without grasping or using it",
    "No-grasp": "keep the hand near the object without touching it",
}


class LLMError(RuntimeError):
    """A request that produced no reply; `reason` is one of timeout, connection, http, malformed."""

    def __init__(self, reason: str, detail: str, retryable: bool = True):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.retryable = retryable


def prompt(label: int, category: str, part: str, n: int) -> str:
    action = AFFORDANCES[label]
    where = "" if label == NO_GRASP else f" Part: {templates.part_name(part)}."
    return (f"Object: {templates.object_name(category)}.{where} Action: {action} ({MEANINGS[action]}).\n"
            f"Write {n} different one-sentence instructions for this action on this object. Each must name the "
            f"{templates.object_name(category)}"
            + ("" if label in (NULL, NO_GRASP) else " and say what to do with the hand")
            + ", in varied wording, like \"Grip the handle of the mug.\" or \"Twist the bottle to open it.\"")


class ChatClient:
    """POST {url}/chat/completions with retries; replies cached in `cache` as <sha256>.json."""

    def __init__(self, url: str, model: str, cache: Path, timeout_s: float = 60.0, retries: int = 2,
                 backoff_s: float = 0.5, log=print):
        self.endpoint = url.rstrip("/") + ("" if url.rstrip("/").endswith("/chat/completions") else "/chat/completions")
        self.model, self.cache, self.timeout_s = model, Path(cache), timeout_s
        self.retries, self.backoff_s = retries, backoff_s
        self.log = log
        self.cache.mkdir(parents=True, exist_ok=True)
        self.requests = 0
        self.cache_hits = 0

    def cache_path(self, prompt_text: str) -> Path:
        digest = hashlib.sha256(json.dumps([self.model, SYSTEM, prompt_text]).encode()).hexdigest()
        return self.cache / f"{digest}.json"

    def complete(self, prompt_text: str) -> str:
        path = self.cache_path(prompt_text)
        if path.exists():
            self.cache_hits += 1
            return json.loads(path.read_text())["reply"]
        reply = self._request(prompt_text)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps({"model": self.model, "prompt": prompt_text, "reply": reply}))
        tmp.replace(path)
        return reply

    def _request(self, prompt_text: str) -> str:
        body = json.dumps({"model": self.model, "temperature": 0, "messages": [
            {"role": "system", "content": SYSTEM}, {"role": "user", "content": prompt_text}]}).encode()
        last = None
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(self.backoff_s * 2 ** (attempt - 1))
            self.requests += 1
            try:
                return self._post(body)
            except LLMError as e:
                last = e
                if not e.retryable:
                    break
                self.log(f"LLM request failed ({e}); attempt {attempt + 1} of {self.retries + 1}")
        raise last

    def _post(self, body: bytes) -> str:
        request = urllib.request.Request(self.endpoint, data=body, headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                raw = response.read()
        except urllib.error.HTTPError as e:
            raise LLMError("http", f"HTTP {e.code} from {self.endpoint}", retryable=e.code >= 500) from None
        except (socket.timeout, TimeoutError):
            raise LLMError("timeout", f"no reply from {self.endpoint} in {self.timeout_s} s") from None
        except urllib.error.URLError as e:
            reason = "timeout" if isinstance(e.reason, (socket.timeout, TimeoutError)) else "connection"
            raise LLMError(reason, f"{self.endpoint}: {e.reason}") from None
        try:
            content = json.loads(raw)["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError):
            raise LLMError("malformed", f"{self.endpoint}: not a chat-completions reply: {raw[:200]!r}",
                           retryable=False) from None
        if not isinstance(content, str):
            raise LLMError("malformed", f"{self.endpoint}: message content is {type(content).__name__}, not text",
                           retryable=False)
        return content


def parse_reply(reply: str) -> list[str] | None:
    """The list of strings in a reply (a JSON list, possibly inside a ``` fence); None if there is none."""
    text = reply.strip()
    if text.startswith("```"):
        text = text.strip("`").partition("\n")[2]
    start, end = text.find("["), text.rfind("]")
    if start < 0 or end < start:
        return None
    try:
        items = json.loads(text[start:end + 1])
    except ValueError:
        return None
    if not isinstance(items, list) or not all(isinstance(s, str) for s in items):
        return None
    return [" ".join(s.split()) for s in items if s.strip()]


def check(text: str, label: int, category: str) -> str:
    """"" when an instruction names the object and an action of its class, else why not."""
    if not templates.names_object(text, category):
        return "no_object"
    if not templates.names_action(text, label):
        return "wrong_action"
    return ""
