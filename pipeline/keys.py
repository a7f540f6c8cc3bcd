"""A stage's key: the hash of canonical JSON of everything its result depends on."""
from __future__ import annotations

import dataclasses
import hashlib
import json

ENGINE_VERSION = 2  # bump when a change to the engine changes what artifacts contain
# 2: each stage builds in its own process with threads and global RNGs set from its seed; library versions in the key
KEY_LENGTH = 16


def canonical_json(obj) -> str:
    """Sorted keys, no whitespace, no NaN; tuples become lists. Floats use Python's shortest repr,
    which round-trips and is the same on every machine."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def params_dict(params) -> dict:
    return json.loads(canonical_json(dataclasses.asdict(params)))


def key_components(stage, params, key_params: dict | None, seed: int, code: dict[str, str],
                   libraries: dict[str, str], upstream: dict[str, str], inputs: dict[str, str]) -> dict:
    """What goes into the key; kept in the manifest so a later run can say why it differs.
    key_params: the params as the stage's `key_params` gives them (None: every field)."""
    return {
        "stage": stage.name,
        "schema_version": stage.schema_version,
        "engine_version": ENGINE_VERSION,
        "seed": seed,
        "params": json.loads(canonical_json(key_params)) if key_params is not None else params_dict(params),
        "code": code,
        "libraries": libraries,
        "upstream": upstream,
        "inputs": inputs,
    }


def key_of(components: dict) -> str:
    return hashlib.sha256(canonical_json(components).encode()).hexdigest()[:KEY_LENGTH]


def explain(old: dict | None, new: dict) -> str:
    """Why a key changed, in words: the first components that differ."""
    if not old:
        return "no earlier artifact"
    reasons = []
    if old.get("params") != new["params"]:
        changed = sorted(k for k in new["params"].keys() | old.get("params", {}).keys()
                         if old.get("params", {}).get(k) != new["params"].get(k))
        reasons.append(f"params changed: {', '.join(changed)}")
    if old.get("code") != new["code"]:
        files = sorted(f for f in new["code"].keys() | old.get("code", {}).keys()
                       if old.get("code", {}).get(f) != new["code"].get(f))
        reasons.append(f"code changed: {', '.join(files)}")
    for part in ("libraries", "upstream", "inputs"):
        if old.get(part) != new[part]:
            names = sorted(n for n in new[part].keys() | old.get(part, {}).keys()
                           if old.get(part, {}).get(n) != new[part].get(n))
            reasons.append(f"{part} changed: {', '.join(names) or 'added to the key'}")
    for part in ("seed", "schema_version", "engine_version"):
        if old.get(part) != new[part]:
            reasons.append(f"{part} changed")
    return "; ".join(reasons) or "same inputs, artifact missing"
