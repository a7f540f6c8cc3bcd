"""The LLM backend's chat-completions client against a small server on 127.0.0.1: normal replies
(cached by model and prompt), slow replies (timeout, retry), malformed JSON, HTTP 500."""
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from schemas.taxonomy import HANDLE_GRASP, TWIST
from stages.instructions import llm


class ChatServer:
    """Answers POST /v1/chat/completions from a script: a list of (delay_s, status, body) per request."""

    def __init__(self):
        self.script, self.requests = [], []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append((self.path, body))
                delay, status, reply = server.script.pop(0) if server.script else (0, 200, server.reply("[]"))
                time.sleep(delay)
                data = reply if isinstance(reply, bytes) else json.dumps(reply).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass   # the client gave up waiting

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_port}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    @staticmethod
    def reply(content: str) -> dict:
        return {"choices": [{"message": {"role": "assistant", "content": content}}]}

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = ChatServer()
    yield s
    s.close()


def client(server, tmp_path, **kw):
    return llm.ChatClient(server.url, "qwen-test", tmp_path / "cache", backoff_s=0.01, log=lambda m: None, **kw)


def test_reply_is_returned_and_a_rerun_reads_the_cache_without_a_request(server, tmp_path):
    server.script = [(0, 200, server.reply('["Grip the handle of the mug."]'))]
    first = client(server, tmp_path).complete("prompt A")
    again = client(server, tmp_path)
    assert again.complete("prompt A") == first == '["Grip the handle of the mug."]'
    assert len(server.requests) == 1 and again.requests == 0 and again.cache_hits == 1
    path, body = server.requests[0]
    assert path == "/v1/chat/completions" and body["model"] == "qwen-test"
    assert body["messages"][-1] == {"role": "user", "content": "prompt A"}


def test_cache_is_keyed_by_model_and_prompt(server, tmp_path):
    server.script = [(0, 200, server.reply('["a"]')), (0, 200, server.reply('["b"]')), (0, 200, server.reply('["c"]'))]
    assert client(server, tmp_path).complete("p") == '["a"]'
    assert client(server, tmp_path).complete("q") == '["b"]'
    other = llm.ChatClient(server.url, "another-model", tmp_path / "cache", log=lambda m: None)
    assert other.complete("p") == '["c"]'
    assert len(server.requests) == 3


def test_slow_reply_times_out_then_the_retry_succeeds(server, tmp_path):
    server.script = [(1.0, 200, server.reply('["late"]')), (0, 200, server.reply('["on time"]'))]
    c = client(server, tmp_path, timeout_s=0.3, retries=1)
    assert c.complete("p") == '["on time"]'
    assert c.requests == 2


def test_only_slow_replies_raise_timeout_and_nothing_is_cached(server, tmp_path):
    server.script = [(1.0, 200, server.reply('["late"]'))] * 2
    c = client(server, tmp_path, timeout_s=0.2, retries=1)
    with pytest.raises(llm.LLMError) as e:
        c.complete("p")
    assert e.value.reason == "timeout" and c.requests == 2
    assert not list((tmp_path / "cache").glob("*.json"))


def test_http_500_is_retried_and_reported_when_it_persists(server, tmp_path):
    server.script = [(0, 500, {"error": "boom"}), (0, 200, server.reply('["ok"]'))]
    assert client(server, tmp_path, retries=2).complete("p") == '["ok"]'
    server.script = [(0, 500, {"error": "boom"})] * 3
    with pytest.raises(llm.LLMError, match="HTTP 500") as e:
        client(server, tmp_path, retries=2).complete("q")
    assert e.value.reason == "http" and len(server.requests) == 2 + 3


def test_http_400_is_not_retried(server, tmp_path):
    server.script = [(0, 400, {"error": "bad model"})]
    with pytest.raises(llm.LLMError, match="HTTP 400"):
        client(server, tmp_path, retries=3).complete("p")
    assert len(server.requests) == 1


def test_malformed_json_body_is_a_malformed_error(server, tmp_path):
    server.script = [(0, 200, b"{not json")]
    with pytest.raises(llm.LLMError) as e:
        client(server, tmp_path, retries=2).complete("p")
    assert e.value.reason == "malformed" and len(server.requests) == 1


def test_connection_refused_is_a_connection_error(tmp_path):
    c = llm.ChatClient("http://127.0.0.1:9/v1", "m", tmp_path, retries=0, log=lambda m: None)
    with pytest.raises(llm.LLMError) as e:
        c.complete("p")
    assert e.value.reason == "connection"


def test_reply_parsing_accepts_a_fenced_list_and_rejects_prose():
    assert llm.parse_reply('```json\n["Grip the mug.", " Hold  it. "]\n```') == ["Grip the mug.", "Hold it."]
    assert llm.parse_reply("Sure! Here are some instructions: grip the mug.") is None
    assert llm.parse_reply('{"instructions": "grip"}') is None
    assert llm.parse_reply('[1, 2]') is None


def test_check_wants_the_object_and_an_action_of_the_class():
    assert llm.check("Grip the handle of the mug.", HANDLE_GRASP, "mug") == ""
    assert llm.check("Grip the handle firmly.", HANDLE_GRASP, "mug") == "no_object"
    assert llm.check("Twist the cap of the mug.", HANDLE_GRASP, "mug") == "wrong_action"
    assert llm.check("Unscrew the jug's cap.", TWIST, "handle-bottle") == ""
