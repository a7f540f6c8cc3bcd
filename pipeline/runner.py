"""Plans keys for the DAG and builds what is stale: every stage in its own process, side by side
where the threads allow (`pipeline.scheduler`)."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.fingerprint import SourceTree
from pipeline.keys import explain, key_components, key_of
from pipeline.profiles import build_params, load_profiles, stage_seed
from pipeline.registry import Dag, resolve_input
from pipeline.store import Store

if TYPE_CHECKING:  # building imports these; deciding that nothing needs building does not
    from pipeline.scheduler import Finished, Request
from schemas.errors import GrasplineError, ProfileError, StageFailed

UNKNOWN_DURATION_S = 1.0  # a never-built stage's weight when ordering by remaining path


@dataclass(frozen=True)
class Plan:
    name: str
    params: object
    seed: int
    key: str
    components: dict
    input_paths: dict[str, str]


@dataclass(frozen=True)
class Outcome:
    name: str
    key: str
    event: str      # "up to date" | "ran" | "reused" | "failed" | "not built"
    why: str = ""
    seconds: float = 0.0
    traceback: str | None = None   # a failed stage's, when the cause was a bug


class Engine:
    def __init__(self, dag: Dag, store: Store, profile: str = "default",
                 overrides: dict[str, dict[str, str]] | None = None,
                 executor: str = "local", workers: int | None = None, ray_address: str | None = None,
                 jobs: int | None = None):
        self.dag = dag
        self.store = store
        self.profile = profile
        self.overrides = overrides or {}
        self.executor = executor
        self.ray_address = ray_address
        self.jobs = jobs or os.cpu_count() or 1
        self.workers = workers or self.jobs
        self.profiles = load_profiles(dag.profiles_file)
        self.sources = SourceTree(dag.source_root, store.root / ".cache" / "modules.json")
        self._plans: dict[str, Plan] = {}
        unknown = set(self.overrides) - set(dag.stages)
        if unknown:
            raise ProfileError(f"--param names unknown stage(s) {', '.join(sorted(unknown))}; "
                               f"known: {', '.join(dag.stages)}")

    # -- planning -----------------------------------------------------------------------------------

    def plan(self, name: str) -> Plan:
        if name in self._plans:
            return self._plans[name]
        stage = self.dag.stages[name]
        overrides = self.overrides.get(name, {})
        params = build_params(stage, self.profiles, self.profile, overrides, self.dag.profiles_file.name)
        seed = stage_seed(self.profiles, self.profile, name, overrides.get("seed"))
        upstream = {u: self.plan(u).key for u in stage.upstream}
        try:  # the stage's own declarations read its params (a dataset source, a reviews folder)
            input_paths = {n: str(resolve_input(p)) for n, p in stage.inputs(params).items()}
            key_params = stage.key_params(params) if stage.key_params else None
        except GrasplineError:
            raise
        except ValueError as e:
            raise ProfileError(f"stage {name!r}: {e}") from None
        inputs = {n: self.store.hashes.tree_hash(Path(p)) for n, p in input_paths.items()}
        module = stage.run_module
        components = key_components(stage, params, key_params, seed, self.sources.fingerprint(module),
                                    self.sources.libraries(module), upstream, inputs)
        plan = Plan(name, params, seed, key_of(components), components, input_paths)
        self._plans[name] = plan
        return plan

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

    def save_caches(self) -> None:
        self.store.hashes.save()
        self.sources.save()

    # -- running ------------------------------------------------------------------------------------

    def run(self, names: list[str] | None = None, force: bool = False, report=print) -> list[Outcome]:
        """Build `names` (default: every stage) and whatever upstream is stale; up-to-date stages are
        only reported. Raises StageFailed naming every stage that failed, after the stages that do not
        depend on them have finished."""
        targets = names or list(self.dag.stages)
        try:
            outcomes, requests = self.requests(targets, force, report)
            outcomes.update(self.build(requests, report))
        finally:
            self.save_caches()
        ordered = [outcomes[self.request_id(n)] for n in self.dag.upstream_closure(targets)]
        _raise_for_failures(ordered)
        return ordered

    def request_id(self, name: str) -> str:
        return f"{name}@{self.plan(name).key}"

    def requests(self, targets: list[str], force: bool, report) -> tuple[dict[str, Outcome], list[Request]]:
        """(outcomes of the stages already up to date, requests to build the others), by request id."""
        needed = self.dag.upstream_closure(targets)
        outcomes, requests = {}, []
        for name in needed:
            plan = self.plan(name)
            forced = force and name in targets
            problem = None if forced else self.store.problem(name, plan.key)
            if problem is None and not forced:
                self.store.set_current(name, self.profile, plan.key, "up to date")
                outcomes[self.request_id(name)] = Outcome(name, plan.key, "up to date")
                report(_describe(outcomes[self.request_id(name)]))
            else:
                requests.append(self._request(name, problem, forced))
        return outcomes, requests

    def _request(self, name: str, problem: str | None, force: bool) -> Request:
        from pipeline.build import BuildSpec
        from pipeline.scheduler import Request

        plan = self.plan(name)
        stage = self.dag.stages[name]
        if force:
            why = "forced"
        elif problem == "missing":
            why = explain(self.previous_components(name), plan.components)
        else:
            why = f"artifact damaged ({problem}); rebuilding"
        spec = BuildSpec(stage=name, key=plan.key, run=stage.run, params=plan.params, seed=plan.seed,
                         profile=self.profile, components=plan.components, input_paths=plan.input_paths,
                         outputs=stage.outputs, store_root=str(self.store.root), threads=stage.threads(plan.params),
                         workers=1, executor=self.executor, ray_address=self.ray_address,
                         libraries=tuple(plan.components["libraries"]), force=force, why=why)
        upstream = tuple(self.request_id(u) for u in stage.upstream)
        return Request(self.request_id(name), spec, upstream, spec.threads, stage.sharded)

    def build(self, requests: list[Request], report=print) -> dict[str, Outcome]:
        """Build the requests side by side (`--jobs`); their outcomes by request id. The requests may
        come from several engines on this store and profile (a sweep)."""
        if not requests:
            return {}
        from pipeline.scheduler import Scheduler

        run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
        outcomes: dict[str, Outcome] = {}

        def on_finish(request: Request, done: Finished) -> None:
            result = done.result
            self.store.hashes.merge(result.hashes)
            if result.event == "failed":
                outcome = Outcome(result.stage, result.key, "failed", result.error, traceback=result.traceback)
            else:
                why = "built by a concurrent run" if result.event == "reused" else request.spec.why
                self.store.set_current(result.stage, self.profile, result.key, result.event, why=why,
                                       seconds=round(result.seconds, 3), run=run_id,
                                       started=_stamp(done.started), finished=_stamp(done.finished),
                                       threads=done.threads, workers=done.workers, alongside=list(done.alongside))
                outcome = Outcome(result.stage, result.key, result.event, why, result.seconds)
            outcomes[request.id] = outcome
            report(_describe(outcome))

        by_id = {r.id: r for r in requests}
        remaining = _remaining_path(requests, lambda r: self._last_duration(r.spec.stage))
        finished, skipped = Scheduler(self.jobs, self.workers, remaining, on_finish=on_finish).run(requests)
        for request_id, why in skipped.items():
            request = by_id[request_id]
            outcomes[request_id] = Outcome(request.spec.stage, request.spec.key, "not built", why)
            report(_describe(outcomes[request_id]))
        return outcomes

    def _last_duration(self, name: str) -> float:
        builds = [r for r in self.store.history(name) if r.get("event") == "ran" and r.get("seconds")]
        same_profile = [r for r in builds if r.get("profile") == self.profile]
        chosen = (same_profile or builds)
        return float(chosen[-1]["seconds"]) if chosen else UNKNOWN_DURATION_S


def _remaining_path(requests: list[Request], weight) -> dict[str, float]:
    """Per request, the heaviest chain of requests from it to the end of the run, itself included."""
    below: dict[str, list[str]] = {r.id: [] for r in requests}
    for r in requests:
        for u in r.upstream:
            if u in below:  # an upstream that is up to date is not in the run
                below[u].append(r.id)
    by_id = {r.id: r for r in requests}
    longest: dict[str, float] = {}
    for r in reversed(requests):  # requests come in topological order
        longest[r.id] = weight(r) + max((longest[d] for d in below[r.id]), default=0.0)
    return {i: longest[i] for i in by_id}


def _raise_for_failures(outcomes: list[Outcome]) -> None:
    failed = [o for o in outcomes if o.event == "failed"]
    if not failed:
        return
    not_built = [o.name for o in outcomes if o.event == "not built"]
    tracebacks = [o.traceback for o in failed if o.traceback]
    summary = "; ".join(o.why for o in failed)
    if len(failed) > 1 or not_built:
        summary = (f"{len(failed)} stage(s) failed ({', '.join(o.name for o in failed)})"
                   + (f", not built: {', '.join(not_built)}" if not_built else "") + f": {summary}")
    raise StageFailed(summary, "\n".join(tracebacks) or None)


def _stamp(seconds: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(seconds))


def _describe(o: Outcome) -> str:
    if o.event == "ran":
        return f"{o.name}: ran ({o.why}) in {o.seconds:.1f} s -> {o.key}"
    if o.event == "reused":
        return f"{o.name}: reused {o.key} ({o.why})"
    if o.event == "failed":
        return f"{o.name}: FAILED: {o.why}"
    if o.event == "not built":
        return f"{o.name}: not built ({o.why})"
    return f"{o.name}: up to date ({o.key})"
