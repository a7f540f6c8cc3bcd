"""Run the benchmarks named on the command line (default: all) and write their JSON results."""
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

BENCHMARKS = ("engine", "ingest", "importers", "pseudo_label", "point_affordance", "image_branch")
RESULTS = Path(__file__).with_name("results")


def main(names: list[str]) -> int:
    RESULTS.mkdir(exist_ok=True)
    for name in names or BENCHMARKS:
        if name not in BENCHMARKS:
            print(f"bench: unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}", file=sys.stderr)
            return 2
        print(f"bench {name} ...", flush=True)
        result = importlib.import_module(f"bench.{name}").run()
        result["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                             "python": platform.python_version()}
        result["date"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        path = RESULTS / f"{name}.json"
        path.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        print(json.dumps(result, indent=1, sort_keys=True))
        print(f"wrote {path}")
    return 0


sys.exit(main(sys.argv[1:]))
