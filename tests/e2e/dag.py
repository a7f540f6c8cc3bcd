"""Run the real DAG's CLI on the tiny profile and find a stage's current artifact."""
import json
import os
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


def artifact(store: Path, stage: str) -> Path:
    key = json.loads((store / stage / "current.json").read_text())["tiny"]
    return store / stage / key
