"""Shared test helpers: run the CLI on the test DAG, compare artifact trees."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TEST_DAG = "tests.pipeline.dagstages"


def dag_env(trace: Path | None = None, **extra) -> dict:
    env = {**os.environ, "GRASPLINE_STAGES": TEST_DAG, "PYTHONUNBUFFERED": "1", **extra}
    env.pop("GRASPLINE_STORE", None)
    if trace:
        env["DAG_TRACE"] = str(trace)
    return env


def graspline(*args, store: Path, trace: Path | None = None, check=True, env=None, **kw) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pipeline.cli", *args, "--store", str(store)]
    proc = subprocess.run(cmd, env=env or dag_env(trace), capture_output=True, text=True, cwd=kw.pop("cwd", REPO), **kw)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def start(*args, store: Path, trace: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "pipeline.cli", *args, "--store", str(store)]
    return subprocess.Popen(cmd, env=dag_env(trace), cwd=REPO, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def kill_group(proc: subprocess.Popen) -> None:
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def wait_for(predicate, timeout_s: float = 60.0, poll_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting")
        time.sleep(poll_s)


def trace_lines(trace: Path) -> list[str]:
    return trace.read_text().splitlines() if trace.exists() else []


def artifact_hashes(store: Path, stage: str) -> dict[str, str]:
    """{relpath: sha256} of one stage's single artifact, without manifest and log (they hold times)."""
    (folder,) = [p for p in (store / stage).iterdir() if p.is_dir() and not p.name.startswith(".")]
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in ("manifest.json", "stage.log")}
