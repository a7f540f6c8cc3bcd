"""The grasp_model artifact: AffordGrasp's generator (hand autoencoder, latent DDPM, DAM), the grasps
it generated for the test objects, and their figures.

    model/grasp_model.safetensors  the generator's weights (hoi/models/grasp_generator.py)
    model/config.json              its GeneratorConfig, hand model, inference settings (DDIM steps, the
                                   guidance scale chosen on val), the object points f reads
    grasps/grasps.parquet          one row per judged grasp (GRASP_COLUMNS): generated ones on the test
                                   split in the canonical pose, in a random yaw, without the DAM and
                                   (refine_steps > 0) refined, and the test split's own grasps
                                   (`source` = "data") judged the same way
    grasps/params.npy              (n, param_dim) float32 hand parameters, row = `row`, object frame
    previews/<category>.png        per action of the category: a generated grasp beside a data grasp
    metrics.json                   overall / per action / per category (test_*, test_yaw_*, test_no_dam_*,
                                   test_refined_*, test_data_*),
                                   the val guidance sweep (val_guidance_*), training figures

Hands are in each object's own frame (ingest's), metres; the hand model is the samples' own
(`hoi.hand_layers`). The judge is ingest's (hoi.grasp.judge), with ingest's limits.
"""
from __future__ import annotations

from schemas.outputs import Array, File, Table

WEIGHTS = "model/grasp_model.safetensors"
CONFIG = "model/config.json"
GRASPS_TABLE = "grasps/grasps.parquet"
PARAMS = "grasps/params.npy"
PREVIEWS = "previews"

SOURCES = ("generated", "data")
TEST_SETS = ("canonical", "yaw", "no_dam", "refined")

GRASP_COLUMNS = {
    "source": "string",              # one of SOURCES
    "test_set": "string",            # one of TEST_SETS (data: canonical; refined: when refine_steps > 0)
    "object_id": "string", "category": "string",
    "action": "string", "label": "int16",   # the instructed class
    "instruction_id": "string", "phrasing": "string",
    "part": "string",                # the part the instruction names ("" for none)
    "predicted": "int16",            # the pseudo_label classifier's class of the grasp (eqs. 31–32)
    "semantic_correct": "bool",
    "accepted": "bool",              # ingest's judge
    "reason": "string",              # why not ("" when accepted)
    "contact": "bool",
    "penetration_volume_cm3": "float32",
    "max_depth_mm": "float32",
    "displacement_cm": "float32",    # holding actions: under −z gravity for 1 s; NaN otherwise
    "held_6dir": "bool",
    "part_share": "float32",         # share of the hand's contacts on the instructed part
    "part_hit": "bool",
    "row": "int32",                  # row in params.npy
}

OUTPUTS = (
    File(WEIGHTS),
    File(CONFIG),
    Table(GRASPS_TABLE, GRASP_COLUMNS, nan_allowed=("displacement_cm",)),
    Array(PARAMS, "float32", 2),
    File(f"{PREVIEWS}/*.png", optional=True),
)
