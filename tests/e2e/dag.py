"""Run the real DAG's CLI on the tiny profile and find a stage's current artifact."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def graspline(*args, store, check=True):
    env = {k: v for k, v in os.environ.items() if k not in ("GRASPLINE_STAGES", "GRASPLINE_STORE")}
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *args, "--profile", "tiny", "--store", str(store)],
                          env=env, cwd=REPO, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"graspline {' '.join(args)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def store_copy(store: Path, copy: Path, stages=None) -> Path:
    """A copy of the session's store (of `stages` only, with its hash cache), for a test that builds in it:
    the session's store stays as every other test, in this worker or another, reads it."""
    copy.mkdir(parents=True)
    for name in [p.name for p in store.iterdir() if p.is_dir()] if stages is None else [*stages, ".cache"]:
        if (store / name).exists():
            shutil.copytree(store / name, copy / name)
    return copy


def artifact(store: Path, stage: str) -> Path:
    key = json.loads((store / stage / "current.json").read_text())["tiny"]
    return store / stage / key
