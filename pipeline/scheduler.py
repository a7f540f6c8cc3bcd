"""Runs the stale stages of a DAG in parallel, each build in a process of its own, within `--jobs` threads.

A stage starts as soon as its upstream is built and its threads fit: the running stages' declared
threads never exceed `jobs` (a stage that declares more than `jobs` runs alone). Among ready stages
the one with the longest remaining path to the end of the DAG starts first (path lengths from each
stage's last recorded build time, one second where none is known). A sharded stage takes at least one
worker and, of the threads left free in that scheduling round, up to `max_workers`.

A failing stage stops its descendants; the stages that do not depend on it run to the end.
"""
from __future__ import annotations

import multiprocessing
import time
from dataclasses import dataclass, field, replace
from multiprocessing.connection import wait

from pipeline.build import BuildResult, BuildSpec, child_main


@dataclass(frozen=True)
class Request:
    """One stage to build: its spec (without workers) and the threads it may use."""

    id: str                      # unique in a run: "<stage>@<key>" (a sweep builds one stage under several keys)
    spec: BuildSpec
    upstream: tuple[str, ...]    # the ids it waits for (those not requested are taken as built)
    threads: int
    sharded: bool


@dataclass
class _Running:
    request: Request
    process: multiprocessing.Process
    conn: object
    slots: int
    workers: int
    started: float = field(default_factory=time.time)
    alongside: set = field(default_factory=set)


@dataclass(frozen=True)
class Finished:
    result: BuildResult
    started: float
    finished: float
    threads: int
    workers: int
    alongside: tuple[str, ...]


class Scheduler:
    def __init__(self, jobs: int, max_workers: int, remaining: dict[str, float], on_start=None, on_finish=None):
        self.jobs = max(1, jobs)
        self.max_workers = max(1, max_workers)
        self.remaining = remaining
        self.on_start = on_start or (lambda request, workers: None)
        self.on_finish = on_finish or (lambda request, finished: None)
        self.context = multiprocessing.get_context("spawn")

    def run(self, requests: list[Request]) -> tuple[dict[str, Finished], dict[str, str]]:
        """Build every request; returns (finished builds by id, {id not built: why})."""
        order = {r.id: i for i, r in enumerate(requests)}
        # an upstream that is not requested is built already: nothing to wait for
        pending = {r.id: replace(r, upstream=tuple(u for u in r.upstream if u in order)) for r in requests}
        running: dict[str, _Running] = {}
        finished: dict[str, Finished] = {}
        skipped: dict[str, str] = {}
        try:
            while pending or running:
                self._skip_blocked(pending, finished, skipped)
                for request, workers in self._choose(pending, running, finished, order):
                    del pending[request.id]
                    self._start(request, workers, running)
                if running:
                    self._collect(running, finished)
        except BaseException:
            for job in running.values():
                job.process.kill()
            raise
        return finished, skipped

    def _skip_blocked(self, pending, finished, skipped) -> None:
        changed = True
        while changed:
            changed = False
            for name, request in list(pending.items()):
                bad = [u for u in request.upstream if u in skipped or
                       (u in finished and finished[u].result.event == "failed")]
                if bad:
                    upstream = bad[0].split("@")[0]
                    skipped[name] = f"upstream {upstream} " + ("failed" if bad[0] in finished else "was not built")
                    del pending[name]
                    changed = True

    def _choose(self, pending, running, finished, order) -> list[tuple[Request, int]]:
        """The requests to start now, with the workers each gets, in priority order."""
        ready = [r for r in pending.values() if all(u in finished for u in r.upstream)]
        ready.sort(key=lambda r: (-self.remaining.get(r.id, 0.0), order[r.id]))
        free = self.jobs - sum(job.slots for job in running.values())
        chosen = []
        for request in ready:
            need = max(request.threads, 1)
            if need <= free or (not running and not chosen):
                chosen.append([request, 1])
                free -= need
        for item in chosen:  # threads left over go to sharded stages, as extra workers
            request = item[0]
            if request.sharded and free > 0:
                extra = min(free, self.max_workers - 1)
                item[1] += extra
                free -= extra
        return [(request, workers) for request, workers in chosen]

    def _start(self, request: Request, workers: int, running: dict) -> None:
        spec = replace(request.spec, workers=workers)
        parent, child = self.context.Pipe(duplex=False)
        process = self.context.Process(target=child_main, args=(spec, child), name=f"graspline-{spec.stage}")
        process.start()
        child.close()
        slots = max(request.threads, workers if request.sharded else 1)
        job = _Running(request, process, parent, slots, workers)
        for other in running.values():
            other.alongside.add(spec.stage)
            job.alongside.add(other.request.spec.stage)
        running[request.id] = job
        self.on_start(request, workers)

    def _collect(self, running: dict, finished: dict) -> None:
        """Wait for at least one build to end; record it."""
        by_conn = {job.conn: request_id for request_id, job in running.items()}
        for conn in wait(list(by_conn)):
            request_id = by_conn[conn]
            job = running.pop(request_id)
            name = job.request.spec.stage
            try:
                result = conn.recv()
            except EOFError:
                job.process.join()
                result = BuildResult(name, job.request.spec.key, "failed",
                                     error=f"stage {name!r}: its build process died (exit code "
                                           f"{job.process.exitcode}) before it reported; rerun to resume")
            job.process.join()
            conn.close()
            done = Finished(result, job.started, time.time(), job.request.threads, job.workers,
                            tuple(sorted(job.alongside)))
            finished[request_id] = done
            self.on_finish(job.request, done)
