"""Importer throughput: samples per second per dataset format, on fixtures written in the real layouts
(tests/importers/fixtures.py) with a fake MANO model, on the tiny profile, in this process.

`<format>_import_samples_per_s`: the importer alone (read, check, pose hands, sample points);
`<format>_ingest_samples_per_s`: `ingest` end to end in a fresh store (hashing the dataset, the
engine's code fingerprint, writing and fsyncing the artifact)."""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

SIZES = {"affordpose": 40, "oakink": 40, "grab": 6, "ho3d": 40}   # files (GRAB: sequences of 240 frames)


def _write(fmt: str, root: Path, n: int) -> Path:
    from tests.importers import fixtures

    if fmt == "affordpose":
        cats = ("mug", "bottle", "knife", "pot")
        return fixtures.write_affordpose(root, [(cats[i % 4], f"{9000 + i}", "Wrap-grasp", 1) for i in range(n)])
    if fmt == "oakink":
        return fixtures.write_oakink(root, [("mug", f"C9{i // 4:04d}", f"{i % 4 + 1:010d}", "0001", None)
                                            for i in range(n)])
    if fmt == "grab":
        return fixtures.write_grab(root, [(f"s{i % 10 + 1}", ("mug", "apple", "cup")[i % 3], "lift", 1)
                                          for i in range(n)])
    return fixtures.write_ho3d(root, [("train", f"SEQ{i // 10}", f"{i % 10:04d}", "025_mug") for i in range(n)])


class _Context:
    """What importer.read_all reads of a stage context: tiny-profile params, the seed, a quiet log."""

    def __init__(self, source: str):
        from pipeline.profiles import build_params, load_profiles
        from pipeline.progress import Logger
        from pipeline.registry import REPO_ROOT, load_dag

        stage = load_dag().stages["ingest"]
        profiles = load_profiles(REPO_ROOT / "stages" / "profiles.toml")
        self.params = build_params(stage, profiles, "tiny", {"source": source, "ho3d_frame_stride": "1"}, "bench")
        self.seed, self.log = 0, Logger("ingest")


def run() -> dict:
    os.environ.pop("GRASPLINE_STAGES", None)
    from stages.ingest.sources import importer
    from tests.importers import fixtures

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        os.environ["GRASPLINE_MANO_MODEL"] = str(fixtures.write_mano(tmp / "MANO_RIGHT.pkl"))
        # a first, untimed ingest pays the imports
        fixtures.run_ingest(tmp / "warm", f"ho3d:{_write('ho3d', tmp / 'warm-data', 2)}", ho3d_frame_stride=1)
        for fmt, n in SIZES.items():
            root = _write(fmt, tmp / fmt, n)
            t0 = time.perf_counter()
            results = importer.read_all(_Context(f"{fmt}:{root}"))
            import_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            art = fixtures.run_ingest(tmp / f"store-{fmt}", f"{fmt}:{root}", ho3d_frame_stride=1)
            ingest_s = time.perf_counter() - t0
            samples = json.loads((art / "metrics.json").read_text())["samples"]
            assert samples == sum(len(r["samples"]) for r in results)
            out[f"{fmt}_samples"] = samples
            out[f"{fmt}_import_samples_per_s"] = round(samples / import_s, 1)
            out[f"{fmt}_ingest_samples_per_s"] = round(samples / ingest_s, 1)
    out["profile"] = "tiny (object_points 1024, hand_points 1024)"
    return out
