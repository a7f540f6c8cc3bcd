"""The ingest artifact: objects and hand–object samples, the contract every downstream stage reads.

    objects/objects.parquet        one row per object instance (OBJECT_COLUMNS)
    objects/meshes/<object_id>.obj watertight mesh, metres, object frame
    objects/points.npy             (n_objects, P, 3) float32 surface points, row order = objects.parquet
    objects/normals.npy            (n_objects, P, 3) float32
    objects/part_index.npy         (n_objects, P) int16: index into the object's parts
    objects/point_label.npy        (n_objects, P) int16: AffordPose-style per-point label (part's primary
                                   affordance); UNLABELLED where a dataset has no per-point labels
    objects/sources.json           dataset sources only: per object_id, the dataset's own identifiers
    samples/samples.parquet        one row per sample (SAMPLE_COLUMNS), row order = the arrays' order
    samples/hand_points-<s>.npy    (n, H, 3) float32 hand surface points, object frame, shard s
    samples/keypoints-<s>.npy      (n, 21, 3) float32 hand keypoints (hoi.shadowhand KEYPOINT_NAMES order);
                                   NaN for a hand without a kinematic model (AffordPose's GraspIt hand)
    sealed/truth.parquet           sample_id, label of the unlabelled pool: evaluation only (`sealed_truth`);
                                   UNLABELLED for datasets that carry no class (OakInk, GRAB, HO-3D)
    previews/                      renders for people; no stage reads them

Samples are in the object frame: the object never moves, the hand is posed around it.
"""
from __future__ import annotations

from pathlib import Path

from schemas.outputs import Array, File, Table

OBJECTS_TABLE = "objects/objects.parquet"
MESH_DIR = "objects/meshes"
OBJECT_POINTS = "objects/points.npy"
OBJECT_NORMALS = "objects/normals.npy"
OBJECT_PART_INDEX = "objects/part_index.npy"
OBJECT_POINT_LABEL = "objects/point_label.npy"
SOURCES = "objects/sources.json"
SAMPLES_TABLE = "samples/samples.parquet"
HAND_POINTS = "samples/hand_points-{shard:05d}.npy"
KEYPOINTS = "samples/keypoints-{shard:05d}.npy"
SEALED_TRUTH = "sealed/truth.parquet"
PREVIEWS = "previews"

POOLS = ("labelled", "unlabelled")
SPLITS = ("train", "val", "test")
UNLABELLED = -1  # `label` of a sample whose class is not known to training code

OBJECT_COLUMNS = {
    "object_id": "string", "category": "string", "pool": "string", "split": "string",
    "params_json": "string",          # the synthetic instance's generator parameters ({} for datasets)
    "part_names_json": "string",      # list of part names, in part-index order
    "part_affordances_json": "string",  # list per part of AffordPose ids it affords
    "mesh": "string",                 # path of the mesh inside the artifact
    "row": "int32",                   # row in the objects/*.npy arrays
}
SAMPLE_COLUMNS = {
    "sample_id": "string", "object_id": "string", "category": "string", "pool": "string", "split": "string",
    "hand_model": "string",           # "shadowhand" | "mano" | "graspit16"
    "label": "int16",                 # affordance class, or UNLABELLED in the unlabelled pool
    "target_part": "string",          # the part the grasp was made for ("" for No-grasp)
    "hand_pose_json": "string",       # the hand model's parameters; keys per model in hoi/hands.py
                                      # (ShadowHand: root_trans, root_rot (3×3), q)
    "shard": "int32", "row": "int32",  # where its arrays are: samples/*-<shard>.npy, row
    "sim_displacement_cm": "float32",     # NaN where not simulated (no hold or hook test; dataset samples)
    "penetration_volume_cm3": "float32",  # NaN for dataset samples (not measured)
    "contact": "bool", "held_6dir": "bool",
}
TRUTH_COLUMNS = {"sample_id": "string", "label": "int16"}

OUTPUTS = (
    Table(OBJECTS_TABLE, OBJECT_COLUMNS),
    File(f"{MESH_DIR}/*.obj"),
    Array(OBJECT_POINTS, "float32", 3),
    Array(OBJECT_NORMALS, "float32", 3),
    Array(OBJECT_PART_INDEX, "int16", 2),
    Array(OBJECT_POINT_LABEL, "int16", 2),
    File(SOURCES, optional=True),                       # dataset sources only
    Table(SAMPLES_TABLE, SAMPLE_COLUMNS, nan_allowed=("sim_displacement_cm", "penetration_volume_cm3")),
    Array(HAND_POINTS.replace("{shard:05d}", "*"), "float32", 3),
    Array(KEYPOINTS.replace("{shard:05d}", "*"), "float32", 3, nan_allowed=True),  # NaN: hands without keypoints
    Table(SEALED_TRUTH, TRUTH_COLUMNS),
    File(f"{PREVIEWS}/*.png", optional=True),           # synthetic world only, preview_samples > 0
)


def sealed_truth(artifact_path: Path, purpose: str):
    """The unlabelled pool's true labels, as {sample_id: label}. Only evaluation code may call this:
    state the purpose (logged by callers); no training or selection may depend on it."""
    import pyarrow.parquet as pq

    if not purpose:
        raise ValueError("sealed_truth: say what the labels are used for")
    table = pq.read_table(Path(artifact_path) / SEALED_TRUTH)
    return dict(zip(table["sample_id"].to_pylist(), table["label"].to_pylist()))
