"""execute throughput: scripted episodes per second with 1 and 2 shard workers (tiny profile without the
learned policy, fresh store; its upstream is built first and not timed). A tiny episode is 1.8–2.3 s of
simulated time at 240 Hz (the default's 3.2–4.2 s), each in a fresh scene, recorded at 30 Hz to MCAP, with
a 3-frame preview strip; the times include starting the shard workers."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path


def run() -> dict:
    os.environ.pop("GRASPLINE_STAGES", None)
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        store = Store(Path(tmp))
        Engine(load_dag(), store, "tiny").run(["grasp_model"], report=lambda line: None)
        for workers in (1, 2):
            shutil.rmtree(Path(tmp) / "execute", ignore_errors=True)
            t0 = time.perf_counter()
            Engine(load_dag(), store, "tiny", overrides={"execute": {"policy_timesteps": "0"}},
                   workers=workers).run(["execute"], report=lambda line: None)
            seconds = time.perf_counter() - t0
            metrics = json.loads((store.artifact_dir("execute", store.current("execute")["tiny"]) / "metrics.json")
                                 .read_text())
            episodes = metrics["generated_episodes"] * (1 - metrics["generated_infeasible_share"]) \
                + metrics["data_episodes"] * (1 - metrics["data_infeasible_share"])
            out[f"execute_tiny_seconds_{workers}_workers"] = seconds
            out[f"execute_tiny_episodes_per_s_{workers}_workers"] = episodes / seconds
            out["execute_tiny_episodes_run"] = episodes
    return out
