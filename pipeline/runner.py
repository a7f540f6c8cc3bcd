"""Plans keys for the DAG and builds what is stale, one stage at a time in topological order."""
from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from pipeline.context import Context
from pipeline.executors import ShardError, make_executor
from pipeline.fingerprint import SourceTree
from pipeline.keys import explain, key_components, key_of, params_dict
from pipeline.locking import exclusive
from pipeline.profiles import build_params, load_profiles, profile_seed
from pipeline.progress import Logger
from pipeline.registry import Dag
from pipeline.store import METRICS, Store

LIBRARIES = ("numpy", "torch", "pyarrow", "safetensors", "trimesh", "open3d", "pybullet", "mujoco",
             "cv2", "mcap", "fpsample", "ray", "stable_baselines3", "scipy")


class StageFailed(RuntimeError):
    pass


@dataclass(frozen=True)
class Plan:
    name: str
    params: object
    key: str
    components: dict
    input_paths: dict[str, str]


@dataclass(frozen=True)
class Outcome:
    name: str
    key: str
    event: str      # "up to date" | "ran" | "reused"
    why: str = ""
    seconds: float = 0.0


class Engine:
    def __init__(self, dag: Dag, store: Store, profile: str = "default",
                 overrides: dict[str, dict[str, str]] | None = None,
                 executor: str = "local", workers: int | None = None, ray_address: str | None = None):
        self.dag = dag
        self.store = store
        self.profile = profile
        self.overrides = overrides or {}
        self.executor_spec = (executor, workers, ray_address)
        self.profiles = load_profiles(dag.profiles_file)
        self.seed = profile_seed(self.profiles, profile)
        self.sources = SourceTree(dag.source_root)
        self._plans: dict[str, Plan] = {}
        unknown = set(self.overrides) - set(dag.stages)
        if unknown:
            raise KeyError(f"--param names unknown stage(s) {', '.join(sorted(unknown))}")

    # -- planning -----------------------------------------------------------------------------------

    def plan(self, name: str) -> Plan:
        if name in self._plans:
            return self._plans[name]
        stage = self.dag.stages[name]
        params = build_params(stage, self.profiles, self.profile, self.overrides.get(name, {}),
                              source=f"{self.dag.profiles_file.name} [{self.profile}]")
        upstream = {u: self.plan(u).key for u in stage.upstream}
        input_paths = {n: str(self._resolve(p)) for n, p in stage.inputs(params).items()}
        inputs = {n: self.store.hashes.tree_hash(Path(p)) for n, p in input_paths.items()}
        code = self.sources.fingerprint(stage.run_module)
        components = key_components(stage, params, self.seed, code, upstream, inputs)
        plan = Plan(name, params, key_of(components), components, input_paths)
        self._plans[name] = plan
        return plan

    def _resolve(self, path: str) -> Path:
        p = Path(path)
        return p if p.is_absolute() else self.dag.source_root / p

    def previous_components(self, name: str) -> dict | None:
        key = self.store.current(name).get(self.profile)
        if not key:
            return None
        try:
            return self.store.artifact(name, key).manifest["components"]
        except (FileNotFoundError, ValueError, KeyError):
            return None

    def status(self, name: str) -> tuple[str, str]:
        plan = self.plan(name)
        problem = self.store.problem(name, plan.key)
        if problem is None:
            return "up to date", plan.key
        previous = self.previous_components(name)
        if problem == "missing" and previous is None:
            return "missing", "never built for this profile"
        why = explain(previous, plan.components) if problem == "missing" else f"artifact damaged: {problem}"
        return "stale", why

    # -- running ------------------------------------------------------------------------------------

    def run(self, names: list[str] | None = None, force: bool = False, report=print) -> list[Outcome]:
        targets = names or list(self.dag.stages)
        outcomes = []
        try:
            for name in self.dag.upstream_closure(targets):
                outcome = self._run_one(name, force=force and name in targets)
                report(_describe(outcome))
                outcomes.append(outcome)
        finally:
            self.store.hashes.save()
        return outcomes

    def _run_one(self, name: str, force: bool) -> Outcome:
        plan = self.plan(name)
        problem = None if force else self.store.problem(name, plan.key)
        if problem is None and not force:
            self.store.set_current(name, self.profile, plan.key, "up to date")
            return Outcome(name, plan.key, "up to date")
        log = Logger(name)
        with exclusive(self.store.lock_path(name, plan.key),
                       on_wait=lambda: log("another run is building this key; waiting for it")):
            if not force:
                problem = self.store.problem(name, plan.key)
                if problem is None:  # built by the run we waited for
                    self.store.set_current(name, self.profile, plan.key, "reused")
                    return Outcome(name, plan.key, "reused", "built by a concurrent run")
            if force:
                why = "forced"
            elif problem == "missing":
                why = explain(self.previous_components(name), plan.components)
            else:
                why = f"artifact damaged ({problem}); rebuilding"
                self.store.discard(name, plan.key)
            seconds = self._build(plan, why, log)
        self.store.set_current(name, self.profile, plan.key, "ran", why=why, seconds=round(seconds, 3))
        return Outcome(name, plan.key, "ran", why, seconds)

    def _build(self, plan: Plan, why: str, log: Logger) -> float:
        stage = self.dag.stages[plan.name]
        out = self.store.open_partial(plan.name, plan.key)
        log.logfile = out / "stage.log"
        upstream = {u: self.store.artifact(u, k) for u, k in plan.components["upstream"].items()}
        log(f"running ({why}); key {plan.key}")
        for u, artifact in upstream.items():
            log(f"reads {u} {artifact.key}")
        for n, p in plan.input_paths.items():
            log(f"reads input {n}: {p} ({plan.components['inputs'][n][:12]})")
        ctx = Context(plan.name, plan.key, plan.params, self.seed, out, upstream, make_executor(*self.executor_spec), log)
        started = time.time()
        t0 = time.perf_counter()
        try:
            module_name, func_name = stage.run.split(":")
            getattr(importlib.import_module(module_name), func_name)(ctx)
        except ShardError as e:
            log(f"FAILED: {e}\n{e.details}")
            raise StageFailed(f"{e} (partial work kept in {out}; rerun to resume)") from e
        except Exception as e:
            log(f"FAILED: {type(e).__name__}: {e}\n{traceback.format_exc()}")
            raise StageFailed(f"stage {plan.name!r} failed: {type(e).__name__}: {e} "
                              f"(log: {out / 'stage.log'})") from e
        seconds = time.perf_counter() - t0
        _check_metrics(plan.name, ctx.metrics)
        (out / METRICS).write_text(json.dumps(ctx.metrics, indent=1, sort_keys=True) + "\n")
        files = [p for p in out.rglob("*") if p.is_file() and not p.relative_to(out).parts[0].startswith("_")]
        log(f"wrote {len(files)} files, {sum(p.stat().st_size for p in files) / 1e6:.1f} MB in {seconds:.1f} s")
        manifest = {
            "stage": plan.name,
            "key": plan.key,
            "profile": self.profile,
            "components": plan.components,
            "params": params_dict(plan.params),
            "inputs": {n: {"path": p, "sha256": plan.components["inputs"][n]} for n, p in plan.input_paths.items()},
            "metrics": ctx.metrics,
            "timings": {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
                        "duration_s": round(seconds, 3)},
            "executor": self.executor_spec[0],
            "versions": _library_versions(),
            "host": {"hostname": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count()},
        }
        self.store.commit(plan.name, plan.key, manifest)
        return seconds


def _check_metrics(stage: str, metrics: dict) -> None:
    for k, v in metrics.items():
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise StageFailed(f"stage {stage!r}: metric {k!r} = {v!r} is not a number (metrics are flat and numeric)")


def _library_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    dist = {"cv2": "opencv-python-headless", "stable_baselines3": "stable-baselines3"}
    out = {"python": platform.python_version()}
    for name in LIBRARIES:
        if name in sys.modules:
            try:
                out[name] = version(dist.get(name, name))
            except PackageNotFoundError:
                out[name] = getattr(sys.modules[name], "__version__", "unknown")
    return out


def _describe(o: Outcome) -> str:
    if o.event == "ran":
        return f"{o.name}: ran ({o.why}) in {o.seconds:.1f} s -> {o.key}"
    if o.event == "reused":
        return f"{o.name}: reused {o.key} ({o.why})"
    return f"{o.name}: up to date ({o.key})"
