"""Shards: a slice of a stage's items, run on an executor; its result is committed atomically.

A shard function is a module-level `fn(shard: Shard) -> dict`. The dict's numpy arrays are stored
as safetensors; any other values must be JSON and ride in the file's metadata. The file is written
under a temporary name and renamed, so after a crash a shard file either is complete or is absent.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

JSON_KEY = "json"


def stable_int(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


def seed_sequence(seed: int, stage: str, *stream):
    """Seeds derive from (global seed, stage, stream...): same key, same numbers, on any worker."""
    import numpy as np

    words = [seed, stable_int(stage)] + [s if isinstance(s, int) else stable_int(str(s)) for s in stream]
    return np.random.SeedSequence(words)


def seed_words(seed: int, stage: str, *stream) -> list[int]:
    """Two 32-bit words from (seed, stage, stream), without numpy (a stage may not import it)."""
    digest = hashlib.sha256(json.dumps([seed, stage, *map(str, stream)]).encode()).digest()
    return [int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little")]


@dataclass(frozen=True)
class Shard:
    stage: str
    name: str
    index: int
    items: list
    seed: int
    params: object
    upstream: dict[str, Path] = field(default_factory=dict)

    def rng(self):
        import numpy as np

        return np.random.default_rng(seed_sequence(self.seed, self.stage, self.name, self.index))

    def torch_seed(self) -> int:
        state = seed_sequence(self.seed, self.stage, self.name, self.index).generate_state(1, dtype="uint64")
        return int(state[0] >> 1)


def write_result(path: Path, result: dict) -> None:
    import numpy as np
    from safetensors.numpy import save

    if not isinstance(result, dict):
        raise TypeError(f"a shard function must return a dict, got {type(result).__name__}")
    arrays = {k: np.ascontiguousarray(v) for k, v in result.items() if isinstance(v, np.ndarray)}
    rest = {k: v for k, v in result.items() if k not in arrays}
    data = save(arrays, metadata={JSON_KEY: json.dumps(rest, sort_keys=True)})
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_result(path: Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        result = {k: f.get_tensor(k) for k in f.keys()}
        result.update(json.loads(f.metadata()[JSON_KEY]))
    return result


def run_shard(fn, shard: Shard) -> dict:
    return fn(shard)
