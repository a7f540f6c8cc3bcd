"""The image branch on the tiny DAG: render_views → crowd_scores → action_affordance → action_segmentation."""
import json

import numpy as np
import pyarrow.parquet as pq

from schemas import images as layout
from schemas import ingest
from tests.e2e.dag import artifact, graspline, store_copy


def table(store, stage, name):
    return pq.read_table(artifact(store, stage) / name).to_pylist()


def test_render_views_has_every_object_with_part_masks_that_index_its_parts(store):
    a = artifact(store, "render_views")
    objects = pq.read_table(artifact(store, "ingest") / ingest.OBJECTS_TABLE).to_pylist()
    views, parts = table(store, "render_views", layout.VIEWS_TABLE), table(store, "render_views", layout.PARTS_TABLE)
    params = json.loads((a / "manifest.json").read_text())["params"]
    assert len(views) == len(objects) * params["views_per_object"]
    images, masks = np.load(a / layout.IMAGES), np.load(a / layout.PART_MASKS)
    assert images.shape == (len(views), params["size"], params["size"], 3) and masks.shape == images.shape[:3]
    n_parts = {}
    for q in parts:
        n_parts[q["object_id"]] = n_parts.get(q["object_id"], 0) + 1
    for v, m, rgb in zip(views, masks, images):
        assert m.max() < n_parts[v["object_id"]] and (m >= 0).sum() == v["pixel_count"] > 0
        assert np.all(rgb[m < 0] == 255)
    assert (a / layout.RENDER_PREVIEW).stat().st_size > 0


def test_crowd_scores_are_means_of_kept_annotators(store):
    scores = table(store, "crowd_scores", layout.SCORES_TABLE)
    workers = {w["worker_id"]: w for w in table(store, "crowd_scores", layout.WORKERS_TABLE)}
    ratings = table(store, "crowd_scores", layout.RATINGS_TABLE)
    assert all(workers[r["worker_id"]]["kept"] for r in ratings)
    assert all(w["kept"] == (w["catch_failed"] <= layout.MAX_CATCH_FAILED) for w in workers.values())
    first = scores[0]
    mine = [r["score"] for r in ratings if r["image_id"] == first["image_id"] and r["action"] == "palm"]
    assert np.isclose(np.mean(mine), first["palm"], atol=1e-3) and len(mine) == first["n_ratings"]
    metrics = json.loads((artifact(store, "crowd_scores") / "metrics.json").read_text())
    assert metrics["annotators_kept"] + metrics["annotators_dropped"] == metrics["annotators"] == len(workers)
    assert "corr_poke_palm" in metrics


def test_action_affordance_predicts_every_image_from_its_test_fold(store):
    a = artifact(store, "action_affordance")
    views = table(store, "render_views", layout.VIEWS_TABLE)
    preds = table(store, "action_affordance", layout.PREDICTIONS_TABLE)
    assert [p["image_id"] for p in preds] == [v["image_id"] for v in views]
    folds_of_object = {}
    for p, v in zip(preds, views):
        folds_of_object.setdefault(v["object_id"], set()).add(p["fold"])
        assert all(5 <= p[act] <= 95 for act in layout.HAND_ACTIONS)
    assert all(len(f) == 1 for f in folds_of_object.values())
    params = json.loads((a / "manifest.json").read_text())["params"]
    saliency = np.load(a / layout.SALIENCY)
    assert saliency.shape == (len(preds), 4, params["train_size"], params["train_size"]) and np.all(saliency >= 0)
    from safetensors.numpy import load_file

    for k in range(params["folds"]):
        assert any(name.startswith("trunk.") for name in load_file(str(a / layout.FOLD_WEIGHTS.format(fold=k))))
    m = json.loads((a / "metrics.json").read_text())
    assert 0.35 < m["random_accuracy_mean"] < 0.65 and 0 <= m["accuracy_mean"] <= 1
    assert m["ceiling_accuracy_mean"] > m["random_accuracy_mean"]
    assert (a / layout.BOUNDS_PLOT).stat().st_size > 0


def test_action_segmentation_masks_ious_sheet_and_preview(store):
    a = artifact(store, "action_segmentation")
    size = np.load(artifact(store, "render_views") / layout.IMAGES, mmap_mode="r").shape[1]
    masks = layout.unpack_masks(np.load(a / layout.MASKS), size)
    preds = table(store, "action_affordance", layout.PREDICTIONS_TABLE)
    assert masks.shape == (len(preds), 4, size, size)
    ious = table(store, "action_segmentation", layout.IOU_TABLE)
    assert ious and all(0 <= r["iou"] <= 1 and r["true_pixels"] > 0 for r in ious)
    m = json.loads((a / "metrics.json").read_text())
    assert m["iou_pairs"] == len(ious) and 0 <= m["iou_mean"] <= 1
    assert (a / layout.SHEET_HTML).read_text().startswith("<!doctype html>")
    assert (a / layout.SEGMENTATION_PREVIEW).stat().st_size > 0


def test_simulated_verdicts_flow_back_into_the_human_evaluation(store, tmp_path):
    verdicts = tmp_path / "reviews"
    graspline("review-simulate-images", "--annotators", "6", "--out", str(verdicts / "simulated.csv"), store=store)
    stimuli = table(store, "action_segmentation", layout.STIMULI_TABLE)
    reviewed = store_copy(store, tmp_path / "store", ("ingest", "render_views", "crowd_scores", "action_affordance"))
    graspline("run", "action_segmentation", "--param", f"action_segmentation.reviews={verdicts}", store=reviewed)
    m = json.loads((artifact(reviewed, "action_segmentation") / "metrics.json").read_text())
    assert m["human_eval_verdicts"] == 6 * len(stimuli)
    if any(not s["catch_action"] for s in stimuli) and m.get("human_eval_annotators_kept"):
        assert 0 <= m["human_eval_accuracy"] <= 1
