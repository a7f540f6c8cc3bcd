"""Benchmarks: `graspline bench [NAME ...]` (`make bench ARGS=NAME`) writes one JSON per benchmark to
bench/results/. Each benchmark is a module here whose `run()` returns its figures as a dict."""
from __future__ import annotations

import importlib
import json
import os
import platform
import time
from pathlib import Path

from schemas.errors import UsageError

BENCHMARKS = ("engine", "ingest", "importers", "pseudo_label", "point_affordance", "grasp_model", "execute",
              "image_branch")
RESULTS = Path(__file__).with_name("results")


def measure(names: list[str]) -> list[Path]:
    """Run the named benchmarks (default: all), print each one's figures and write them to RESULTS;
    the files written. Every name is checked before any benchmark runs."""
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise UsageError(f"bench: unknown benchmark(s) {', '.join(map(repr, unknown))}; known: {', '.join(BENCHMARKS)}")
    RESULTS.mkdir(exist_ok=True)
    written = []
    for name in names or BENCHMARKS:
        print(f"bench {name} ...", flush=True)
        result = importlib.import_module(f"bench.{name}").run()
        result["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                             "python": platform.python_version()}
        result["date"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        path = RESULTS / f"{name}.json"
        path.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        print(json.dumps(result, indent=1, sort_keys=True))
        print(f"wrote {path}")
        written.append(path)
    return written
