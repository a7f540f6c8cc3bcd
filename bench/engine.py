"""Engine overhead: a no-op run of the 10-stage test chain and of the real default DAG (when the store
holds it built), and the cost of one shard."""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CHAIN = [f"chain_{i}" for i in range(10)]


def _cli(args, env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", *args], env=env, cwd=REPO, check=True, capture_output=True)
    return time.perf_counter() - t0


def run() -> dict:
    os.environ["GRASPLINE_STAGES"] = "tests.pipeline.dagstages"
    env = dict(os.environ)
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "store"
        args = ["run", *CHAIN, "--profile", "tiny", "--store", str(store)]
        _cli(args, env)  # build once
        cli_s = [_cli(args, env) for _ in range(5)]
        interpreter_s = [_cli_bare(env) for _ in range(5)]
        in_process_s = []
        for _ in range(5):
            t0 = time.perf_counter()
            Engine(load_dag(), Store(store), "tiny").run(CHAIN, report=lambda line: None)
            in_process_s.append(time.perf_counter() - t0)
        shards = _shard_overhead(Path(tmp))
    return {
        **_default_dag_noop(),
        "noop_10_stage_run_cli_s": statistics.median(cli_s),
        "python_interpreter_start_s": statistics.median(interpreter_s),
        "noop_10_stage_run_beyond_interpreter_s": statistics.median(cli_s) - statistics.median(interpreter_s),
        "noop_10_stage_run_in_process_s": statistics.median(in_process_s),
        **shards,
    }


def _default_dag_noop(runs: int = 11) -> dict:
    """A no-op `graspline run` of the whole default DAG, whole process, median of `runs` (in the store
    `graspline bench --store` names, which it sets as $GRASPLINE_STORE; skipped unless every stage there
    is up to date)."""
    env = {k: v for k, v in os.environ.items() if k != "GRASPLINE_STAGES"}
    store = env.get("GRASPLINE_STORE") or str(REPO / "artifacts")
    status = subprocess.run([sys.executable, "-m", "pipeline.cli", "status", "--profile", "default", "--store", store],
                            env=env, cwd=REPO, capture_output=True, text=True)
    lines = status.stdout.splitlines()
    if status.returncode or not lines or not all(": up to date" in line for line in lines):
        return {"noop_default_dag_note": "the default DAG is not built in the store: not measured"}
    args = ["run", "--profile", "default", "--store", store]
    _cli(args, env)  # warm the file system cache
    times = sorted(_cli(args, env) for _ in range(runs))
    bare = statistics.median(_cli_bare(env) for _ in range(runs))
    return {"noop_default_dag_cli_s": statistics.median(times), "noop_default_dag_cli_min_s": times[0],
            "noop_default_dag_cli_max_s": times[-1], "noop_default_dag_runs": runs,
            "noop_default_dag_python_start_s": bare}


def _cli_bare(env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], env=env, check=True)
    return time.perf_counter() - t0


def _shard_overhead(tmp: Path) -> dict:
    """(time for n shards − time for 1 shard) / (n − 1), trivial shards, 2 local workers."""
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    def timed(n_shards: int, workers: int) -> float:
        store = Store(tmp / f"s{n_shards}-{workers}")
        overrides = {"numbers": {"n": str(n_shards), "shard_size": "1"}}
        t0 = time.perf_counter()
        Engine(load_dag(), store, "tiny", overrides, workers=workers).run(["numbers"], report=lambda line: None)
        return time.perf_counter() - t0

    out = {}
    for workers in (1, 2):
        one, many = timed(1, workers), timed(201, workers)
        out[f"shard_overhead_ms_per_shard_{workers}_workers"] = 1000 * (many - one) / 200
        out[f"stage_with_1_shard_s_{workers}_workers"] = one
    return out
