"""Executors run shards: `local` (a process pool, the default) and `ray` (one task per shard).

Both call the same `run_shard` on the same `Shard`, and the driver writes every result file, so
both produce the same bytes. Workers run one math thread each: results do not depend on how many
cores a machine has, and two workers do not fight over two cores.
"""
from __future__ import annotations

import os
import sys
import traceback

from pipeline.shards import Shard, run_shard

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class ShardError(RuntimeError):
    def __init__(self, shard: Shard, cause: BaseException, details: str):
        super().__init__(f"stage {shard.stage!r}: shard {shard.name}/{shard.index} "
                         f"({len(shard.items)} items) failed: {type(cause).__name__}: {cause}")
        self.shard = shard
        self.cause = cause
        self.details = details


PR_SET_PDEATHSIG = 1  # prctl(2): the kernel sends the child this signal when its parent dies


def die_with_parent() -> None:
    """A build or shard process must not outlive the process that started it (a killed run leaves no
    orphan computing on)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except OSError:
            pass


def _init_worker():
    die_with_parent()
    for var in THREAD_VARS:
        os.environ[var] = "1"


class LocalExecutor:
    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1

    def run(self, fn, shards: list[Shard], on_done) -> None:
        if not shards:
            return
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from multiprocessing import get_context

        # spawn, not fork: the driver may hold torch's thread pools, which do not survive a fork
        pool = ProcessPoolExecutor(min(self.workers, len(shards)), mp_context=get_context("spawn"),
                                   initializer=_init_worker)
        try:
            pending = {pool.submit(run_shard, fn, shard): shard for shard in shards}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    shard = pending.pop(future)
                    try:
                        result = future.result()
                    except Exception as e:
                        details = getattr(e.__cause__, "tb", None) or "".join(traceback.format_exception(e))
                        raise ShardError(shard, e, details) from e
                    on_done(shard, result)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Without an address, starts a local Ray with `workers` CPUs; with one, joins that cluster.

    Workers must see the store's path (a shared file system) and the same code (this repo on PYTHONPATH).
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        self.workers = workers or os.cpu_count() or 1
        self.address = address

    def run(self, fn, shards: list[Shard], on_done) -> None:
        if not shards:
            return
        import ray

        from pipeline.registry import REPO_ROOT

        if not ray.is_initialized():
            env = {"env_vars": {"PYTHONPATH": str(REPO_ROOT), **{v: "1" for v in THREAD_VARS}}}
            kwargs = (dict(address=self.address) if self.address
                      else dict(num_cpus=self.workers, include_dashboard=False))
            ray.init(runtime_env=env, log_to_driver=False, configure_logging=False, **kwargs)
        remote = ray.remote(num_cpus=1, max_retries=0)(run_shard)
        pending = {remote.remote(fn, shard): shard for shard in shards}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    shard = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as e:
                        cause = getattr(e, "cause", None) or e
                        raise ShardError(shard, cause, str(e)) from e
                    on_done(shard, result)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def make_executor(name: str, workers: int | None, ray_address: str | None):
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(workers, ray_address)
    raise ValueError(f"unknown executor {name!r}; expected 'local' or 'ray'")
