"""The point_affordance artifact: a text-conditioned per-point affordance model and its maps.

    model/point_affordance.safetensors  the trained network's weights (hoi/models/point_affordance.py)
    model/config.json                   the network's size params, so a reader can rebuild it, and how it
                                        reads an instruction (text_tokens, text_snap, text_snap_temperature)
                                        and how many turns a map is voted over (yaw_votes)
    model/text_bank.safetensors         "sentences": (N, 384) float32, the sentence embeddings of the
                                        training instructions, which an instruction is snapped towards
    maps/maps.parquet                   one row per (sample, instruction) of an action class (MAP_COLUMNS);
                                        row = row in maps.npy
    maps/maps.npy                       (n_maps, P) float32 per-point affordance probability, points in the
                                        order of ingest's objects/points.npy row `object_row`
    evaluation/items.parquet            per (test set, sample, instruction) of the test split: aIoU, AUC,
                                        SIM, MAE (EVAL_COLUMNS); the test sets are the seen phrasings, the
                                        held-out ones ("unseen_phrasing"), the hand-written ones, and the
                                        seen ones with each object in a random yaw / random rotation
    previews/<category>-<k>.png         heat maps of a few test objects per category with their instruction
    metrics.json                        overall / per category / per action on unseen instances, per test
                                        set (test_*, test_unseen_phrasing_*, test_handwritten_*, test_yaw_*,
                                        test_so3_*; val_* alike), robustness

Pose: the network expects an object upright with +z up (the synthetic world's object frame; the
importers keep each dataset's own object frame, so on real data "up" is that frame's z); it is
trained with random turns about +z (`rotation`), so its heading is free.
Coordinates are normalised per object (bounding-box centre at 0, largest half-extent 1).

Ground truth of a (sample, instruction) is binary per point: 1 where the point's part affords the
instructed action (ingest's part_index and part_affordances_json), as AffordPose's per-vertex labels.
Only instructions of the 8 actions get maps: Null and No-grasp instruct no region.
"""
from __future__ import annotations

from pathlib import Path

from schemas.outputs import Array, File, Table

WEIGHTS = "model/point_affordance.safetensors"
CONFIG = "model/config.json"
TEXT_BANK = "model/text_bank.safetensors"
MAPS_TABLE = "maps/maps.parquet"
MAPS = "maps/maps.npy"
EVAL_TABLE = "evaluation/items.parquet"
PREVIEWS = "previews"

MAP_COLUMNS = {
    "instruction_id": "string", "sample_id": "string", "object_id": "string", "category": "string",
    "split": "string", "label": "int16",
    "object_row": "int32",   # row of the object in ingest's objects/*.npy
    "text_row": "int32",     # row of the instruction in the instructions artifact's embeddings
    "phrasing": "string",    # the instruction's bank (schemas.instructions.PHRASINGS)
}
EVAL_COLUMNS = {
    "instruction_id": "string", "category": "string", "label": "int16",
    "test_set": "string",    # stages/point_affordance/evaluation.py TEST_SETS: seen, unseen_phrasing, ...
    "aiou": "float32", "auc": "float32", "sim": "float32", "mae": "float32",   # NaN where undefined
}

OUTPUTS = (
    File(WEIGHTS),
    File(CONFIG),
    File(TEXT_BANK),
    Table(MAPS_TABLE, MAP_COLUMNS),
    Array(MAPS, "float32", 2),
    Table(EVAL_TABLE, EVAL_COLUMNS, nan_allowed=("aiou", "auc", "sim", "mae")),
    File(f"{PREVIEWS}/*.png", optional=True),   # only categories with test objects, preview_per_category > 0
)


def read_maps(artifact_path: Path, mmap: bool = True):
    """(rows of maps.parquet as dicts, maps (n, P) float32) of a point_affordance artifact."""
    import numpy as np
    import pyarrow.parquet as pq

    root = Path(artifact_path)
    return pq.read_table(root / MAPS_TABLE).to_pylist(), np.load(root / MAPS, mmap_mode="r" if mmap else None)
