"""ingest throughput: accepted samples per second with 1 and 2 workers (tiny profile, fresh store)."""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path


def run() -> dict:
    os.environ.pop("GRASPLINE_STAGES", None)
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    out = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            store = Store(Path(tmp))
            t0 = time.perf_counter()
            Engine(load_dag(), store, "tiny", workers=workers).run(["ingest"], report=lambda line: None)
            seconds = time.perf_counter() - t0
            key = store.current("ingest")["tiny"]
            metrics = json.loads((store.artifact_dir("ingest", key) / "metrics.json").read_text())
        out[f"ingest_tiny_seconds_{workers}_workers"] = seconds
        out[f"ingest_tiny_samples_per_s_{workers}_workers"] = metrics["samples"] / seconds
        out[f"ingest_tiny_objects_per_s_{workers}_workers"] = metrics["objects"] / seconds
        out["ingest_tiny_samples"] = metrics["samples"]
    return out
