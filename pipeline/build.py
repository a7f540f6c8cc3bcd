"""Builds one stage's artifact, in a process of its own.

The scheduler starts one process per stage build (spawned, not forked), so what a stage does to the
process — torch's thread count, the global RNGs, environment variables — dies with it: a stage's
result never depends on which stage ran before it. Before the stage's code is imported, the process
gets the stage's thread count (OMP / MKL / OpenBLAS variables, and torch's when the stage imports
torch) and its global RNGs (python, numpy, torch) are seeded from the stage's seed.

The child takes the key's lock, builds in the partial folder, checks the declared outputs and commits;
it sends back a `BuildResult` (and the file hashes it computed, for the parent's cache).
"""
from __future__ import annotations

import importlib
import json
import os
import platform
import random
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.executors import THREAD_VARS, ShardError, die_with_parent, make_executor
from pipeline.keys import params_dict
from pipeline.locking import exclusive
from pipeline.progress import Logger
from pipeline.store import METRICS, Store
from schemas.errors import GrasplineError, SchemaError, StageFailed


@dataclass(frozen=True)
class BuildSpec:
    """Everything a stage's build needs; picklable, so it crosses into the build process."""

    stage: str
    key: str
    run: str                    # "module:function"
    params: object
    seed: int
    profile: str
    components: dict
    input_paths: dict[str, str]
    outputs: tuple
    store_root: str
    threads: int                # math threads of the stage's own process
    workers: int                # shard worker processes the scheduler granted
    executor: str = "local"
    ray_address: str | None = None
    libraries: tuple[str, ...] = ()   # third-party distributions the stage's code imports
    force: bool = False
    why: str = ""


@dataclass(frozen=True)
class BuildResult:
    stage: str
    key: str
    event: str                  # "ran" | "reused" | "failed"
    seconds: float = 0.0
    error: str = ""
    traceback: str | None = None     # set when the cause was not a GrasplineError (a bug)
    hashes: dict = field(default_factory=dict)


def child_main(spec: BuildSpec, conn) -> None:
    """Entry point of the build process: isolate, build, send the result back through `conn`."""
    die_with_parent()
    isolate(spec.threads, spec.seed, spec.stage, spec.libraries)
    store = Store(Path(spec.store_root))
    try:
        result = build(spec, store)
    except StageFailed as e:
        result = BuildResult(spec.stage, spec.key, "failed", error=str(e), traceback=e.traceback)
    except BaseException as e:  # an engine bug: hand it to the parent with its traceback
        result = BuildResult(spec.stage, spec.key, "failed", error=f"{type(e).__name__}: {e}",
                             traceback=traceback.format_exc())
    conn.send(BuildResult(**{**result.__dict__, "hashes": store.hashes.updated}))
    conn.close()


def isolate(threads: int, seed: int, stage: str, libraries: tuple[str, ...]) -> None:
    """The process-wide state a stage sees: its thread count and seeded global RNGs (numpy's and
    torch's only where the stage's code imports them: importing torch costs seconds)."""
    from pipeline.shards import seed_words

    for var in THREAD_VARS:
        os.environ[var] = str(threads)
    words = seed_words(seed, stage, "global")
    random.seed(words[0])
    if "numpy" in libraries:
        import numpy as np

        np.random.seed(words[0])
    if "torch" in libraries:
        import torch

        torch.set_num_threads(threads)
        torch.manual_seed(words[0] << 32 | words[1])


def build(spec: BuildSpec, store: Store) -> BuildResult:
    """Take the key's lock, build unless a concurrent run just did, commit."""
    log = Logger(spec.stage)
    with exclusive(store.lock_path(spec.stage, spec.key),
                   on_wait=lambda: log("another run is building this key; waiting for it")):
        problem = store.problem(spec.stage, spec.key)
        if problem is None and not spec.force:
            return BuildResult(spec.stage, spec.key, "reused")
        if problem not in (None, "missing"):
            log(f"artifact damaged ({problem}); rebuilding")
            store.discard(spec.stage, spec.key)
        seconds = _build(spec, store, log)
    return BuildResult(spec.stage, spec.key, "ran", seconds)


def _build(spec: BuildSpec, store: Store, log: Logger) -> float:
    out = store.open_partial(spec.stage, spec.key)
    log.logfile = out / "stage.log"
    upstream = {u: store.artifact(u, k) for u, k in spec.components["upstream"].items()}
    log(f"running ({spec.why}); key {spec.key}; {spec.threads} thread(s), {spec.workers} shard worker(s)")
    for name, artifact in upstream.items():
        log(f"reads {name} {artifact.key}")
    for name, path in spec.input_paths.items():
        log(f"reads input {name}: {path} ({spec.components['inputs'][name][:12]})")
    from pipeline.context import Context

    ctx = Context(spec.stage, spec.key, spec.params, spec.seed, out, upstream,
                  {n: Path(p) for n, p in spec.input_paths.items()},
                  make_executor(spec.executor, spec.workers, spec.ray_address), log, spec.profile)
    started = time.time()
    t0 = time.perf_counter()
    _run_stage(spec, ctx, log, out)
    seconds = time.perf_counter() - t0
    _check_metrics(spec.stage, ctx.metrics)
    (out / METRICS).write_text(json.dumps(ctx.metrics, indent=1, sort_keys=True) + "\n")
    _check_outputs(spec, out, log)
    files = [p for p in out.rglob("*") if p.is_file() and not p.relative_to(out).parts[0].startswith("_")]
    log(f"wrote {len(files)} files, {sum(p.stat().st_size for p in files) / 1e6:.1f} MB in {seconds:.1f} s")
    manifest = {
        "stage": spec.stage,
        "key": spec.key,
        "profile": spec.profile,
        "components": spec.components,
        "params": {**params_dict(spec.params), "seed": spec.seed},
        "inputs": {n: {"path": p, "sha256": spec.components["inputs"][n]} for n, p in spec.input_paths.items()},
        "metrics": ctx.metrics,
        "timings": {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
                    "duration_s": round(seconds, 3), "threads": spec.threads, "workers": spec.workers,
                    **ctx.timings},
        "executor": spec.executor,
        "versions": _library_versions(),
        "host": host(),
    }
    store.commit(spec.stage, spec.key, manifest)
    return seconds


def _run_stage(spec: BuildSpec, ctx, log: Logger, out: Path) -> None:
    try:
        module_name, func_name = spec.run.split(":")
        getattr(importlib.import_module(module_name), func_name)(ctx)
    except ShardError as e:
        log.to_file(f"FAILED: {e}\n{e.details}")
        bug = None if isinstance(e.cause, GrasplineError) else e.details
        raise StageFailed(f"{e} (partial work kept in {out}; rerun to resume; log: {out / 'stage.log'})", bug) from e
    except GrasplineError as e:
        log.to_file(f"FAILED: {type(e).__name__}: {e}\n{traceback.format_exc()}")
        raise StageFailed(f"stage {spec.stage!r} failed: {e} (log: {out / 'stage.log'})") from e
    except Exception as e:
        details = traceback.format_exc()
        log.to_file(f"FAILED: {type(e).__name__}: {e}\n{details}")
        raise StageFailed(f"stage {spec.stage!r} failed: {type(e).__name__}: {e} (log: {out / 'stage.log'})",
                          details) from e


def _check_outputs(spec: BuildSpec, out: Path, log: Logger) -> None:
    from schemas.outputs import check

    problems = check(out, spec.outputs)
    if problems:
        message = (f"stage {spec.stage!r}: its artifact does not match the declared outputs; nothing committed: "
                   + "; ".join(problems))
        log.to_file(f"FAILED: {message}")
        raise StageFailed(message) from SchemaError(message)


def _check_metrics(stage: str, metrics: dict) -> None:
    for k, v in metrics.items():
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise StageFailed(f"stage {stage!r}: metric {k!r} = {v!r} is not a number (metrics are flat and numeric)")


def host() -> dict:
    """The machine a build ran on; the CPU model is what float results depend on."""
    return {"hostname": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "cpu_model": cpu_model()}


def cpu_model() -> str:
    """The model name with its family and model numbers: virtual machines may report one name ("AMD
    EPYC") for CPU generations whose vector units round floats differently."""
    try:
        fields = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
        if "model name" in fields:
            numbers = ", ".join(f"{name} {fields[name]}" for name in ("cpu family", "model") if name in fields)
            return f"{fields['model name']} ({numbers})" if numbers else fields["model name"]
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _library_versions() -> dict[str, str]:
    """Versions of the libraries this build imported (the key holds those its code imports)."""
    from importlib.metadata import PackageNotFoundError, version

    dist = {"cv2": "opencv-python-headless", "stable_baselines3": "stable-baselines3", "PIL": "pillow"}
    out = {"python": platform.python_version()}
    for name in ("numpy", "torch", "pyarrow", "safetensors", "trimesh", "open3d", "pybullet", "mujoco", "cv2",
                 "mcap", "fpsample", "ray", "stable_baselines3", "scipy", "PIL"):
        if name in sys.modules:
            try:
                out[name] = version(dist.get(name, name))
            except PackageNotFoundError:
                out[name] = getattr(sys.modules[name], "__version__", "unknown")
    return out
