"""`graspline.lock`: per profile and stage, the key, a digest of the artifact's bytes, and the CPU it was
made on, so that CI can tell "same key, same bytes" from "same key, different bytes" (float kernels
differ between CPU models).

    {"default": {"ingest": {"key": "…", "digest": "…", "cpu_model": "…"}, …}, "tiny": {…}}

A stage that was not built in the store when the lock was written has a key and no digest.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from pipeline.keys import explain

LOCK_FILE = "graspline.lock"
UNDIGESTED = ("stage.log",)   # files whose bytes hold times, not results


def artifact_digest(manifest: dict, run_facts: tuple[str, ...] = ()) -> str:
    """sha256 over the manifest's (file, sha256) list, less the log and the stage's `run_facts`: the
    artifact's result bytes in one hash."""
    lines = [f"{path}\0{entry['sha256']}\n" for path, entry in sorted(manifest["files"].items())
             if path.split("/")[-1] not in UNDIGESTED and path not in run_facts]
    return hashlib.sha256("".join(lines).encode()).hexdigest()[:32]


def read(path: Path) -> dict:
    """{profile: {stage: {"key", "digest"?, "cpu_model"?}}}; a lock of keys only (older) reads as such."""
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    return {profile: {stage: entry if isinstance(entry, dict) else {"key": entry} for stage, entry in stages.items()}
            for profile, stages in data.items()}


def entries(engine) -> dict[str, dict]:
    """The lock entries of every stage for the engine's profile, digests where the artifact is built."""
    out = {}
    for name in engine.dag.stages:
        key = engine.plan(name).key
        entry = {"key": key}
        manifest = _manifest(engine, name, key)
        if manifest is not None:
            entry["digest"] = artifact_digest(manifest, engine.dag.stages[name].run_facts)
            entry["cpu_model"] = manifest.get("host", {}).get("cpu_model", "unknown")
        out[name] = entry
    return out


def compare(engine, locked: dict[str, dict], cpu_now: str) -> list[tuple[str, bool, str]]:
    """Per stage: (name, key matches, what to say)."""
    rows = []
    for name in engine.dag.stages:
        plan = engine.plan(name)
        entry = locked.get(name)
        if entry is not None and entry["key"] != plan.key:
            old = _manifest(engine, name, entry["key"])
            why = explain(old["components"], plan.components) if old else "the locked key's artifact is not here"
            rows.append((name, False, f"key differs: {plan.key} vs lock {entry['key']} ({why})"))
            continue
        manifest = _manifest(engine, name, plan.key)
        rows.append((name, entry is not None,
                     verdict(entry, plan.key, manifest, engine.dag.stages[name].run_facts, cpu_now)))
    return rows


def verdict(entry: dict | None, key: str, manifest: dict | None, run_facts: tuple[str, ...], cpu_now: str) -> str:
    """What the lock's `entry` says of the artifact of `key` (its `manifest`, None when not built here)."""
    if entry is None:
        return f"not in {LOCK_FILE} (key {key})"
    if entry["key"] != key:
        return f"key differs: {key} vs lock {entry['key']}"
    if "digest" not in entry:
        return "key matches (the lock records no bytes)"
    if manifest is None:
        return "key matches (not built here: bytes not compared)"
    if artifact_digest(manifest, run_facts) == entry["digest"]:
        return "key matches, bytes match"
    made_on = entry.get("cpu_model", "unknown")
    built_on = manifest.get("host", {}).get("cpu_model", cpu_now)
    return f"key matches, bytes differ (made on {made_on}, now {built_on})"


def _manifest(engine, name: str, key: str) -> dict | None:
    if engine.store.problem(name, key) is not None:
        return None
    return engine.store.artifact(name, key).manifest
