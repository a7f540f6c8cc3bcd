"""A toy ingest artifact for pseudo_label tests: spheres with a hand-point blob whose position gives the class.

Written straight in ingest's layout (schemas/ingest.py), small enough to train on in seconds.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from schemas import ingest as layout
from schemas.outputs import arrow_schema

CLASSES = (1, 5, 7)                      # Handle-grasp, Wrap-grasp, Support: the other classes are absent
# hand above, beside or below the ball: classes that a turn about the up axis (z) leaves unchanged
DIRECTIONS = {1: (0, 0, 1.0), 5: (1.0, 0, 0), 7: (0, 0, -1.0)}
OBJECT_POINTS, HAND_POINTS = 128, 64
# pseudo_label params small enough for the toy world: a round trains in a few seconds
TOY = dict(num_points=64, groups=8, group_size=8, token_hidden=8, width=16, depth=1, heads=2, head_hidden=32,
           epochs=100, round_epochs=5, batch_size=8, max_rounds=3, sheet_size=6, sheet_image_px=48, min_val_per_class=2)
SPLITS = {"labelled": ("train",) * 4 + ("val",) * 2 + ("test",) * 2, "unlabelled": ("train",) * 4}


def _pose(centre) -> dict:
    return {"root_trans": centre.tolist(), "root_rot": np.eye(3).reshape(-1).tolist(), "q": [0.0] * 24}


def make_toy_ingest(root: Path, per_instance: int = 2, seed: int = 0) -> Path:
    """Writes the artifact folder `root`; each instance gets `per_instance` samples of every class."""
    rng = np.random.default_rng(seed)
    for sub in ("objects", "samples", "sealed"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    objects, points, samples, truth, hands = [], [], [], [], []
    for pool, splits in SPLITS.items():
        for i, split in enumerate(splits):
            object_id = f"ball-{pool[0]}{i:03d}"
            radius = rng.uniform(0.05, 0.1)
            surface = rng.normal(size=(OBJECT_POINTS, 3))
            points.append(surface / np.linalg.norm(surface, axis=1, keepdims=True) * radius + rng.normal(0, 0.01, 3))
            objects.append({"object_id": object_id, "category": "ball", "pool": pool, "split": split,
                            "params_json": "{}", "part_names_json": "[]", "part_affordances_json": "[]",
                            "mesh": "", "row": len(objects)})
            for c in CLASSES:
                for j in range(per_instance):
                    centre = points[-1].mean(0) + np.array(DIRECTIONS[c]) * radius * 1.3
                    hands.append(centre + rng.normal(0, 0.2 * radius, (HAND_POINTS, 3)))
                    sample_id = f"{object_id}-{c}{j}"
                    label = c if pool == "labelled" else layout.UNLABELLED
                    if pool == "unlabelled":
                        truth.append({"sample_id": sample_id, "label": c})
                    samples.append({"sample_id": sample_id, "object_id": object_id, "category": "ball", "pool": pool,
                                    "split": split, "hand_model": "shadowhand", "label": label, "target_part": "",
                                    "hand_pose_json": json.dumps(_pose(centre)), "shard": 0, "row": len(hands) - 1,
                                    "sim_displacement_cm": 0.0, "penetration_volume_cm3": 0.0, "contact": True,
                                    "held_6dir": True})
    np.save(root / layout.OBJECT_POINTS, np.stack(points).astype(np.float32))
    np.save(root / layout.HAND_POINTS.format(shard=0), np.stack(hands).astype(np.float32))
    np.save(root / layout.KEYPOINTS.format(shard=0), np.zeros((len(hands), 21, 3), np.float32))
    pq.write_table(pa.Table.from_pylist(objects, schema=arrow_schema(layout.OBJECT_COLUMNS)),
                   root / layout.OBJECTS_TABLE)
    pq.write_table(pa.Table.from_pylist(samples, schema=arrow_schema(layout.SAMPLE_COLUMNS)),
                   root / layout.SAMPLES_TABLE)
    pq.write_table(pa.Table.from_pylist(truth, schema=arrow_schema(layout.TRUTH_COLUMNS)), root / layout.SEALED_TRUTH)
    return root


def run_stage(tmp_path: Path, ingest: Path, reviews: Path, name: str = "out", **overrides) -> tuple[Path, dict]:
    """Run pseudo_label's `run(ctx)` in this process on `ingest` with the TOY params; (output folder, metrics)."""
    from pipeline.context import Context
    from pipeline.progress import Logger
    from pipeline.store import Artifact
    from stages.pseudo_label.params import PseudoLabelParams
    from stages.pseudo_label.run import run

    params = PseudoLabelParams(**{**TOY, "reviews": str(reviews), **overrides})
    out = tmp_path / name
    out.mkdir()
    ctx = Context("pseudo_label", "test", params, 0, out, {"ingest": Artifact("ingest", "toy", ingest)},
                  {"reviews": Path(params.reviews)}, None, Logger("pseudo_label"))
    run(ctx)
    return out, ctx.metrics
