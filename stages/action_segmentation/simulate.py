"""Simulated annotators for the synthetic world's segmentation sheet (`make review-simulate-images`).

    graspline review-simulate-images [--profile P] [--store DIR] [--annotators N] [--out CSV]

Reads the current action_segmentation artifact of the profile, and writes verdicts (the format in
reviews/action_segmentation/README.md) to its reviews folder as `simulated.csv`. A careful annotator
looks at the highlighted region and picks the action whose true part mask covers most of it, with
Gumbel noise; a careless one picks at random, catch trials included.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from pipeline.registry import resolve_input
from pipeline.store import Store
from schemas import images as layout

COLUMNS = ("stimulus_id", "annotator", "action", "created_at")


def write_verdicts(store: Store, profile: str, *, annotators: int, careless_share: float, seed: int,
                   out: Path | None = None) -> tuple[Path, int]:
    """Simulated verdicts on the sheet of the profile's current action_segmentation artifact, written to
    `out` (default: `simulated.csv` in the artifact's reviews folder). Returns (the file, its rows)."""
    seg = store.current_artifact("action_segmentation", profile)
    manifest = seg.manifest
    upstream = manifest["components"]["upstream"]
    render = store.artifact_dir("render_views", upstream["render_views"])
    affordance = store.artifact_dir("action_affordance", upstream["action_affordance"])
    rows = verdicts(seg.path, render, affordance, annotators, careless_share, seed)
    out = out or resolve_input(manifest["params"]["reviews"]) / "simulated.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return out, len(rows)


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
