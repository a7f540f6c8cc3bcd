"""The image branch's artifacts: rendered views, crowd scores, the affordance model, segmentations.

render_views
    views/views.parquet        one row per image (VIEW_COLUMNS); row order = the arrays' order
    views/images.npy           (n_images, S, S, 3) uint8 RGB, the object on a white background
    views/part_masks.npy       (n_images, S, S) int16: index into the object's parts, BACKGROUND = -1
    parts/parts.parquet        one row per (object, part) (PART_COLUMNS): how much the part affords
                               each hand action, and the geometry that says so
    previews/contact-sheet.png images with their part masks, for people

crowd_scores
    scores/scores.parquet      one row per image (SCORE_COLUMNS): mean score per hand action, 0-100
    ratings/ratings.parquet    the kept annotators' ratings (RATING_COLUMNS), one row per (worker, image, action)
    workers/workers.parquet    every annotator (WORKER_COLUMNS): catch questions failed, kept or dropped
    sealed/latent.parquet      synthetic crowd only: the latent plausibility the annotators scattered
                               around (image_id + one column per action); evaluation only (`sealed_latent`)

action_affordance
    folds/folds.parquet        image_id, fold (images of one object share a fold)
    predictions/predictions.parquet  one row per image (PREDICTION_COLUMNS), predicted while in the test fold
    weights/fold-<k>.safetensors     the fold's network (the early-stopping checkpoint)
    saliency/saliency.npy      (n_images, 4, s, s) float16, row order = predictions.parquet: |guided-
                               backprop gradient| of each action's score w.r.t. the input pixels (max over
                               colour channels), by the fold model that had the image in its test set;
                               s = the training resolution. (Computed here because the network's code
                               belongs to this stage and stages do not import each other.)
    plots/bounds.png           the paper's Fig. 4: random-agent and noise-ceiling accuracy, and the model's

action_segmentation
    masks/masks.npy            (n_images, 4, S, ⌈S / 8⌉) uint8, row order = predictions.parquet: each
                               action's GrabCut mask, np.packbits along the last axis (`unpack_masks`)
    masks/iou.parquet          one row per (image, action) with a non-empty true mask (IOU_COLUMNS)
    sheet/sheet.html           the human-evaluation sheet (§6.3), self-contained
    sheet/stimuli.csv          its blank verdict CSV, one row per stimulus (reviews/action_segmentation/README.md)
    sheet/stimuli.parquet      the stimuli (STIMULUS_COLUMNS), catch trials included
    previews/grid.png          images with their 4 saliency maps and masks

Image ids are "<object_id>-v<view>". Hand actions are always in HAND_ACTIONS order.
"""
from __future__ import annotations

from pathlib import Path

from schemas.outputs import Array, File, Table

HAND_ACTIONS: tuple[str, ...] = ("pinch", "clench", "poke", "palm")
BACKGROUND = -1
AFFORDS_THRESHOLD = 0.5   # a part "affords" an action (its pixels enter the true mask) at this degree

# render_views
VIEWS_TABLE = "views/views.parquet"
IMAGES = "views/images.npy"
PART_MASKS = "views/part_masks.npy"
PARTS_TABLE = "parts/parts.parquet"
RENDER_PREVIEW = "previews/contact-sheet.png"

VIEW_COLUMNS = {
    "image_id": "string", "object_id": "string", "category": "string",
    "view": "int16", "yaw_deg": "float32", "pitch_deg": "float32",
    "pixel_count": "int32",          # object pixels in the rendered image
    "size_pixels": "float32",        # object pixels on the human-scale reference (SIZE_REFERENCE_*)
    "size_long_px": "float32",       # longer side of the object's min-area rectangle there, pixels
    "size_short_px": "float32",      # shorter side, pixels
    "extent_m": "float32",           # longest side of the object's bounding box, metres
}
# The paper shows each object beside a human silhouette; ours is a fixed scale: a 2 m tall frame of
# SIZE_REFERENCE_PX pixels, so 1 px = 2 m / SIZE_REFERENCE_PX whatever the render's zoom.
SIZE_REFERENCE_PX = 224
SIZE_REFERENCE_M = 2.0

PART_COLUMNS = {
    "object_id": "string", "part": "int16", "name": "string",
    "pinch": "float32", "clench": "float32", "poke": "float32", "palm": "float32",  # degree in [0, 1]
    "thickness_m": "float32",        # median local thickness (inward ray to the opposite wall)
    "length_m": "float32", "width_m": "float32",  # the two largest principal extents of its points
    "flat_share": "float32",         # share of its surface facing one direction (a flat face)
}

# crowd_scores
SCORES_TABLE = "scores/scores.parquet"
RATINGS_TABLE = "ratings/ratings.parquet"
WORKERS_TABLE = "workers/workers.parquet"
SEALED_LATENT = "sealed/latent.parquet"

SCORE_COLUMNS = {
    "image_id": "string", "pinch": "float32", "clench": "float32", "poke": "float32", "palm": "float32",
    "n_ratings": "int16",            # kept annotators who scored the image
    "familiarity": "float32",        # mean familiarity answer
}
RATING_COLUMNS = {
    "worker_id": "string", "image_id": "string", "action": "string",
    "score": "float32",              # 0-100
    "familiarity": "float32",        # the familiarity answer asked with this action (4 per image)
}
WORKER_COLUMNS = {"worker_id": "string", "catch_failed": "int16", "catch_asked": "int16", "kept": "bool"}
LATENT_COLUMNS = {"image_id": "string", **{a: "float32" for a in HAND_ACTIONS}}  # 0-100, like the scores

# The real path: a folder of MTurk exports turned into two CSV layouts (any number of files each).
CROWD_RATINGS_GLOB = "ratings*.csv"  # worker_id,image_id,action,score,familiarity  (action in HAND_ACTIONS)
CROWD_CATCH_GLOB = "catch*.csv"      # worker_id,question,answer,expected            (4 questions per worker)
MAX_CATCH_FAILED = 2                 # annotators failing more than this many are dropped (§4)

# action_affordance
FOLDS_TABLE = "folds/folds.parquet"
PREDICTIONS_TABLE = "predictions/predictions.parquet"
FOLD_WEIGHTS = "weights/fold-{fold}.safetensors"
SALIENCY = "saliency/saliency.npy"
BOUNDS_PLOT = "plots/bounds.png"
FOLDS_COLUMNS = {"image_id": "string", "fold": "int16"}
PREDICTION_COLUMNS = {"image_id": "string", "fold": "int16",
                      "pinch": "float32", "clench": "float32", "poke": "float32", "palm": "float32"}

# action_segmentation
MASKS = "masks/masks.npy"
IOU_TABLE = "masks/iou.parquet"
SHEET_HTML = "sheet/sheet.html"
SHEET_CSV = "sheet/stimuli.csv"
STIMULI_TABLE = "sheet/stimuli.parquet"
SEGMENTATION_PREVIEW = "previews/grid.png"
IOU_COLUMNS = {"image_id": "string", "action": "string", "iou": "float32",
               "true_pixels": "int32", "mask_pixels": "int32",
               # the IoU of the object's whole foreground mask: the no-localisation baseline
               "whole_object_iou": "float32",
               # the IoU of the map's candidate region (> candidate) alone, before GrabCut
               "candidate_iou": "float32",
               "mask_object_share": "float32",  # the share of the object's foreground the mask covers
               # how well the normalised map ranks the true pixels above the rest of the object; NaN if one
               # side is empty
               "map_auc": "float32"}
STIMULUS_COLUMNS = {
    "stimulus_id": "string", "image_id": "string",
    "predicted_action": "string",    # the action with the highest predicted score: the one segmented
    "catch_action": "string",        # catch trials: the action the overlay tells the annotator to pick; else ""
}

# What each stage's artifact holds (checked by the engine before commit; schemas/outputs.py)
RENDER_VIEWS_OUTPUTS = (
    Table(VIEWS_TABLE, VIEW_COLUMNS),
    Array(IMAGES, "uint8", 4),
    Array(PART_MASKS, "int16", 3),
    Table(PARTS_TABLE, PART_COLUMNS),
    File(RENDER_PREVIEW, optional=True),
)
CROWD_SCORES_OUTPUTS = (
    Table(SCORES_TABLE, SCORE_COLUMNS),
    Table(RATINGS_TABLE, RATING_COLUMNS),
    Table(WORKERS_TABLE, WORKER_COLUMNS),
    Table(SEALED_LATENT, LATENT_COLUMNS, optional=True),   # synthetic crowd only
)
ACTION_AFFORDANCE_OUTPUTS = (
    Table(FOLDS_TABLE, FOLDS_COLUMNS),
    Table(PREDICTIONS_TABLE, PREDICTION_COLUMNS),
    File(FOLD_WEIGHTS.format(fold="*")),
    Array(SALIENCY, "float16", 4),
    File(BOUNDS_PLOT),
)
ACTION_SEGMENTATION_OUTPUTS = (
    Array(MASKS, "uint8", 4),
    Table(IOU_TABLE, IOU_COLUMNS, nan_allowed=("map_auc",)),
    File(SHEET_HTML),
    File(SHEET_CSV),
    Table(STIMULI_TABLE, STIMULUS_COLUMNS),
    File(SEGMENTATION_PREVIEW, optional=True),
)


def image_id(object_id: str, view: int) -> str:
    return f"{object_id}-v{view}"


def unpack_masks(packed, size: int):
    import numpy as np

    return np.unpackbits(packed, axis=-1)[..., :size].astype(bool)


def sealed_latent(artifact_path: Path, purpose: str) -> dict[str, tuple[float, ...]]:
    """The synthetic crowd's latent plausibility per image, {image_id: (pinch, clench, poke, palm)} on
    0-100. Only evaluation code may call this: no training or selection may depend on it."""
    import pyarrow.parquet as pq

    if not purpose:
        raise ValueError("sealed_latent: say what the latent scores are used for")
    path = Path(artifact_path) / SEALED_LATENT
    if not path.exists():
        return {}
    table = pq.read_table(path).to_pydict()
    return {i: tuple(float(table[a][k]) for a in HAND_ACTIONS) for k, i in enumerate(table["image_id"])}
