"""A small DAG of test stages (not shipped as product), used through `GRASPLINE_STAGES`.

    numbers ─► total
    train               (checkpointed training)
    external            (reads an external input folder)
    chain_0 ─► chain_1 ─► … ─► chain_9   (the no-op benchmark)
    probe_a, probe_b    (record the process state a stage sees: threads, RNG draws)
    declared            (writes a table its declared outputs may or may not accept)

The stages that use torch run from `dagtorch` (a build imports torch only for a stage whose code does).
Each shard execution and training step appends a line to $DAG_TRACE when it is set, so tests can
tell what really ran.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline import Stage
from schemas.outputs import File, Table

PROFILES_FILE = Path(__file__).with_name("dagprofiles.toml")


def trace(line: str) -> None:
    path = os.environ.get("DAG_TRACE")
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


@dataclass(frozen=True)
class NumbersParams:
    n: int = 40
    """How many numbers."""
    shard_size: int = 4
    """Numbers per shard."""
    sleep_s: float = 0.0
    """Pause in each shard (to give kill tests a window)."""
    fail_shard: int = -1
    """A shard index that raises (-1: none)."""


def numbers_shard(shard):
    import numpy as np

    trace(f"shard {shard.index} pid {os.getpid()}")
    time.sleep(shard.params.sleep_s)
    if shard.index == shard.params.fail_shard:
        raise RuntimeError(f"boom in shard {shard.index}")
    x = np.asarray(shard.items, dtype=np.float64)
    noise = shard.rng().normal(size=len(x))
    return {"values": (x ** 2 + noise).astype(np.float32), "count": len(x)}


def run_numbers(ctx):
    import numpy as np

    results = ctx.map(numbers_shard, range(ctx.params.n), ctx.params.shard_size, name="numbers")
    values = np.concatenate([r["values"] for r in results])
    np.save(ctx.out / "values.npy", values)
    ctx.metrics["count"] = int(sum(r["count"] for r in results))
    ctx.metrics["mean"] = float(values.mean())


@dataclass(frozen=True)
class TotalParams:
    scale: float = 1.0
    """Multiplies the total."""


def run_total(ctx):
    import numpy as np

    values = np.load(ctx.upstream["numbers"] / "values.npy")
    ctx.write_json("total.json", {"total": float(values.sum()) * ctx.params.scale})


@dataclass(frozen=True)
class TrainParams:
    steps: int = 30
    """Optimiser steps."""
    every: int = 5
    """Checkpoint interval in steps."""
    sleep_s: float = 0.0
    """Pause per step (kill tests)."""


@dataclass(frozen=True)
class ExternalParams:
    root: str = "data"
    """Folder whose files are an external input."""


def run_external(ctx):
    root = Path(ctx.params.root)
    ctx.write_json("listing.json", sorted(p.name for p in root.iterdir()))


@dataclass(frozen=True)
class ChainParams:
    width: int = 1
    """Unused; every stage needs a params type."""


def run_chain(ctx):
    trace(f"chain {ctx.stage}")
    (ctx.out / "out.txt").write_text(ctx.stage)


@dataclass(frozen=True)
class ProbeParams:
    threads: int = 1
    """Threads the stage declares."""
    disturb: bool = False
    """Leave the process changed: threads, RNGs and an environment variable (a careless stage)."""


@dataclass(frozen=True)
class DeclaredParams:
    mistake: str = ""
    """'' writes what is declared; 'missing-file', 'missing-column', 'type', 'nan' write that mistake."""


def run_declared(ctx):
    import pyarrow as pa
    import pyarrow.parquet as pq

    mistake = ctx.params.mistake
    columns = {"item": pa.array(["a", "b"]),
               "score": pa.array([0.5, float("nan") if mistake == "nan" else 1.0], pa.float32())}
    if mistake == "missing-column":
        del columns["score"]
    if mistake == "type":
        columns["score"] = pa.array([1, 2], pa.int32())
    pq.write_table(pa.table(columns), ctx.out / "table.parquet")
    if mistake != "missing-file":
        (ctx.out / "notes.txt").write_text("notes")


DECLARED_OUTPUTS = (Table("table.parquet", {"item": "string", "score": "float32"}), File("notes.txt"))


STAGES = [
    Stage("numbers", NumbersParams, "tests.pipeline.dagstages:run_numbers", sharded=True),
    Stage("total", TotalParams, "tests.pipeline.dagstages:run_total", upstream=("numbers",)),
    Stage("train", TrainParams, "tests.pipeline.dagtorch:run_train"),
    Stage("external", ExternalParams, "tests.pipeline.dagstages:run_external", inputs=lambda p: {"root": p.root}),
] + [
    Stage(f"chain_{i}", ChainParams, "tests.pipeline.dagstages:run_chain", upstream=(f"chain_{i - 1}",) if i else ())
    for i in range(10)
] + [
    Stage("probe_a", ProbeParams, "tests.pipeline.dagtorch:run_probe", threads=lambda p: p.threads),
    Stage("probe_b", ProbeParams, "tests.pipeline.dagtorch:run_probe", threads=lambda p: p.threads),
    Stage("declared", DeclaredParams, "tests.pipeline.dagstages:run_declared", outputs=DECLARED_OUTPUTS),
]
