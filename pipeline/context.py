"""`ctx`: what a stage's `run(ctx)` gets from the engine."""
from __future__ import annotations

import json
from pathlib import Path

from pipeline.checkpoint import Checkpointer
from pipeline.progress import Logger
from pipeline.shards import Shard, read_result, seed_sequence, write_result
from pipeline.store import Artifact


class Context:
    """out: the folder to write into (the partial folder; committed when run returns).
    params: the stage's params. seed: the stage's seed. upstream: {stage name: Artifact}, read-only.
    inputs: {name: absolute path} of the stage's external inputs, resolved by the engine (`~` and
      paths relative to the repository expanded once); their content is in the key.
    metrics: a flat dict of numbers, written to metrics.json; units in key names. Only what the
      result is: the same whether or not the run was killed and resumed.
    timings: facts of this run (seconds, per-item times, the step a training resumed from), written
      to the manifest's "timings", never to an artifact file: they differ from run to run (a stage
      whose files hold such facts names them in its declaration's `run_facts`).
    profile: the profile being built (a fact of the run: the key does not hold it).
    """

    def __init__(self, stage: str, key: str, params, seed: int, out: Path,
                 upstream: dict[str, Artifact], inputs: dict[str, Path], executor, log: Logger,
                 profile: str = ""):
        self.stage = stage
        self.key = key
        self.params = params
        self.seed = seed
        self.out = out
        self.upstream = upstream
        self.inputs = inputs
        self.executor = executor
        self.log = log
        self.profile = profile
        self.metrics: dict[str, float] = {}
        self.timings: dict[str, float] = {}

    def rng(self, *stream):
        """A numpy Generator seeded from (global seed, stage, stream)."""
        import numpy as np

        return np.random.default_rng(seed_sequence(self.seed, self.stage, *stream))

    def torch_seed(self, *stream) -> int:
        return int(seed_sequence(self.seed, self.stage, *stream).generate_state(1, dtype="uint64")[0] >> 1)

    def map(self, fn, items: list, shard_size: int, name: str = "map", unit: str = "items") -> list[dict]:
        """Run `fn(shard)` over `items` in shards on the executor; returns the results in order.

        Finished shards are committed as they arrive; on a rerun after a crash they are read back
        and only the missing ones run.
        """
        items = list(items)
        if shard_size < 1:
            raise ValueError(f"stage {self.stage!r}: shard_size must be ≥ 1, got {shard_size}")
        folder = self.out / "_shards" / f"{name}-{len(items)}x{shard_size}"
        folder.mkdir(parents=True, exist_ok=True)
        upstream = {n: a.path for n, a in self.upstream.items()}
        shards = [Shard(self.stage, name, i, items[start:start + shard_size], self.seed, self.params, upstream)
                  for i, start in enumerate(range(0, len(items), shard_size))]

        def path(shard):
            return folder / f"{shard.index:05d}.safetensors"

        todo = [s for s in shards if not path(s).exists()]
        progress = self.log.progress(len(items), unit)
        if len(todo) < len(shards):
            progress.skip(sum(len(s.items) for s in shards if s not in todo))
            self.log(f"{name}: resuming, {len(shards) - len(todo)} of {len(shards)} shards already done")

        def on_done(shard, result):
            write_result(path(shard), result)
            progress.advance(len(shard.items))

        self.executor.run(fn, todo, on_done)
        return [read_result(path(s)) for s in shards]

    def checkpointer(self, name: str = "train", every: int = 100) -> Checkpointer:
        """Training checkpoints inside the partial folder, kept across crashes until commit."""
        return Checkpointer(self.out / "_checkpoints" / name, every, self.log)

    def write_json(self, relpath: str, obj) -> Path:
        path = self.out / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n")
        return path
