"""Simulated annotators for the synthetic world's segmentation sheet (`make review-simulate-images`).

    python -m stages.action_segmentation.simulate [--profile P] [--store DIR] [--annotators N] [--out CSV]

Reads the current action_segmentation artifact of the profile, and writes verdicts (the format in
reviews/action_segmentation/README.md) to its reviews folder as `simulated.csv`. A careful annotator
looks at the highlighted region and picks the action whose true part mask covers most of it, with
Gumbel noise; a careless one picks at random, catch trials included.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

from schemas import images as layout


def artifact(store: Path, stage: str, key: str) -> Path:
    return store / stage / key


def simulate(store: Path, profile: str, annotators: int, careless_share: float, seed: int) -> tuple[list[dict], Path]:
    from pipeline.registry import resolve_input

    current = store / "action_segmentation" / "current.json"
    if not current.exists():
        raise SystemExit(f"simulate: {current} not found: "
                         f"run `graspline run action_segmentation --profile {profile}` first")
    key = json.loads(current.read_text()).get(profile)
    if key is None:
        raise SystemExit(f"simulate: no action_segmentation artifact for profile {profile!r} in {store}")
    seg = artifact(store, "action_segmentation", key)
    manifest = json.loads((seg / "manifest.json").read_text())
    render = artifact(store, "render_views", manifest["components"]["upstream"]["render_views"])
    affordance = artifact(store, "action_affordance", manifest["components"]["upstream"]["action_affordance"])
    rows = verdicts(seg, render, affordance, annotators, careless_share, seed)
    return rows, resolve_input(manifest["params"]["reviews"])


def verdicts(seg: Path, render: Path, affordance: Path, annotators: int, careless_share: float,
             seed: int) -> list[dict]:
    """Simulated verdict rows on the sheet of the action_segmentation artifact at `seg`."""
    import pyarrow.parquet as pq

    from stages.action_segmentation.run import true_masks

    stimuli = pq.read_table(seg / layout.STIMULI_TABLE).to_pylist()
    views = pq.read_table(render / layout.VIEWS_TABLE).to_pylist()
    parts = pq.read_table(render / layout.PARTS_TABLE).to_pylist()
    preds = pq.read_table(affordance / layout.PREDICTIONS_TABLE, columns=["image_id"]).to_pylist()
    masks = np.load(seg / layout.MASKS, mmap_mode="r")
    part_masks = np.load(render / layout.PART_MASKS, mmap_mode="r")
    size = part_masks.shape[1]
    view_row = {v["image_id"]: i for i, v in enumerate(views)}
    pred_row = {q["image_id"]: i for i, q in enumerate(preds)}
    rng = np.random.default_rng(seed)
    careless = rng.uniform(size=annotators) < careless_share
    rows = []
    for s in stimuli:
        action = layout.HAND_ACTIONS.index(s["predicted_action"])
        shown = layout.unpack_masks(masks[pred_row[s["image_id"]]], size)[action]
        view = views[view_row[s["image_id"]]]
        truth = true_masks(np.asarray(part_masks[view_row[s["image_id"]]]), parts, view["object_id"])
        cover = np.array([(shown & t).sum() for t in truth]) / max(int(shown.sum()), 1)  # (4,)
        for k in range(annotators):
            if careless[k]:
                choice = rng.integers(4)
            elif s["catch_action"]:
                choice = layout.HAND_ACTIONS.index(s["catch_action"]) if rng.uniform() < 0.95 else rng.integers(4)
            else:
                choice = int(np.argmax(3.0 * cover + rng.gumbel(size=4)))
            rows.append({"stimulus_id": s["stimulus_id"], "annotator": f"sim{k:03d}",
                         "action": layout.HAND_ACTIONS[int(choice)], "created_at": "1970-01-01T00:00:00Z"})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--store", default=None, help="artifact store (default: $GRASPLINE_STORE or ./artifacts)")
    ap.add_argument("--annotators", type=int, default=24)
    ap.add_argument("--careless-share", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="CSV to write (default: <reviews folder>/simulated.csv)")
    args = ap.parse_args(argv)
    from pipeline.registry import REPO_ROOT

    store = Path(args.store or os.environ.get("GRASPLINE_STORE") or REPO_ROOT / "artifacts")
    rows, folder = simulate(store, args.profile, args.annotators, args.careless_share, args.seed)
    out = Path(args.out) if args.out else folder / "simulated.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["stimulus_id", "annotator", "action", "created_at"])
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {len(rows)} simulated verdicts to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
