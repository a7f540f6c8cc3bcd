"""action_segmentation: §6.1's post-processing recovers a salient part, and §6.3's verdicts are read,
checked and scored as the paper does."""
import numpy as np
import pytest

from schemas import images as layout
from stages.action_segmentation import run, segment, sheet
from stages.action_segmentation.params import ActionSegmentationParams


def two_part_object(size=96):
    """A red block (left) and a blue block (right) on white; and a speck away from them."""
    rgb = np.full((size, size, 3), 255, np.uint8)
    q = size // 4
    rgb[q:3 * q, q:2 * q] = (200, 40, 40)
    rgb[q:3 * q, 2 * q:3 * q] = (40, 40, 200)
    rgb[2:4, 2:4] = (0, 0, 0)
    left = np.zeros((size, size), bool)
    left[q:3 * q, q:2 * q] = True
    return rgb, left


def test_foreground_is_the_largest_contour_only():
    rgb, left = two_part_object()
    fg = segment.foreground_mask(rgb)
    assert not fg[2:4, 2:4].any()
    assert fg.sum() == 2 * left.sum()


def test_saliency_on_one_part_segments_that_part_for_its_action_and_not_for_the_others():
    rgb, left = two_part_object()
    saliency = np.full((4, 48, 48), 0.1, np.float32)
    saliency[1, 12:36, 12:24] = 5.0   # clench is salient on the left block (saliency at half resolution)
    saliency[2, 12:36, 24:36] = 5.0   # poke on the right block
    masks, maps, fg = segment.segment(rgb, saliency, ActionSegmentationParams())
    assert maps.max() <= 1.0 + 1e-6
    assert segment.map_auc(maps[1], left, fg) > 0.9 and segment.map_auc(maps[2], left, fg) < 0.1
    assert segment.iou(masks[1], left) > 0.8
    assert segment.iou(masks[2], ~left & segment.foreground_mask(rgb)) > 0.8
    assert segment.iou(masks[1], masks[2]) < 0.1


def test_grabcut_on_a_smaller_image_gives_full_size_masks_on_the_object():
    rgb, left = two_part_object(size=192)
    saliency = np.full((4, 48, 48), 0.1, np.float32)
    saliency[1, 12:36, 12:24] = 5.0
    full, _, fg = segment.segment(rgb, saliency, ActionSegmentationParams(grabcut_size=192))
    small, _, _ = segment.segment(rgb, saliency, ActionSegmentationParams(grabcut_size=64))
    assert small.shape == full.shape == (4, 192, 192) and not (small & ~fg).any()
    assert segment.iou(small[1], left) > 0.8 and segment.iou(small[1], full[1]) > 0.9


def test_an_action_with_weaker_gradients_overall_still_gets_the_part_it_looks_at():
    rgb, left = two_part_object()
    saliency = np.full((4, 48, 48), 0.1, np.float32)
    saliency[1, 12:36, 12:24] = 5.0                  # clench: strong gradients, on the left block
    saliency[2] = 0.01
    saliency[2, 12:36, 24:36] = 0.5                  # poke: ten times weaker everywhere, on the right block
    masks, _, _ = segment.segment(rgb, saliency, ActionSegmentationParams())
    assert segment.iou(masks[2], ~left & segment.foreground_mask(rgb)) > 0.8
    assert segment.iou(masks[1], left) > 0.8


def test_iou_metrics_report_the_candidate_region_and_how_much_of_the_object_a_mask_covers():
    def pair(action, iou, candidate, share, auc):
        return {"image_id": "mug-t000-v0", "action": action, "iou": iou, "true_pixels": 10, "mask_pixels": 90,
                "whole_object_iou": 0.1, "candidate_iou": candidate, "mask_object_share": share, "map_auc": auc}
    ious = [pair("pinch", 0.2, 0.5, 0.9, 0.7), pair("palm", 0.6, 0.3, 0.5, float("nan"))]
    preds = [{"image_id": "mug-t000-v0", "pinch": 10.0, "clench": 0.0, "poke": 0.0, "palm": 50.0}]
    m = run.iou_metrics(ious, preds)
    assert m["mask_object_share_pinch"] == 0.9 and m["mask_object_share_mean"] == pytest.approx(0.7)
    assert m["iou_candidate_palm"] == 0.3 and m["iou_candidate_mean"] == pytest.approx(0.4)
    assert m["map_auc_mean"] == 0.7                  # a NaN AUC (one side of the object empty) is left out
    assert m["iou_top_action_mean"] == 0.6           # palm is the image's top predicted action


def test_map_auc_is_a_half_for_a_flat_map_and_ranks_ties_half():
    fg = np.ones((4, 4), bool)
    truth = np.zeros((4, 4), bool)
    truth[:2] = True
    assert segment.map_auc(np.ones((4, 4)), truth, fg) == 0.5
    assert segment.map_auc(truth.astype(float), truth, fg) == 1.0
    assert np.isnan(segment.map_auc(np.ones((4, 4)), fg, fg))     # no pixel of the object outside the truth


def test_box_filter_scales_with_the_image_side():
    fg = np.ones((224, 224), bool)
    sal = np.zeros((4, 224, 224), np.float32)
    sal[0, 112, 112] = 1.0
    spread = (segment.action_maps(sal, fg, blur=20)[0] > 0).sum()
    assert spread == 20 * 20


class FakeCtx:
    def __init__(self, reviews):
        self.params = ActionSegmentationParams(reviews=str(reviews))
        self.inputs = {"reviews": reviews}


STIMULI = [{"stimulus_id": f"s{k:03d}", "predicted_action": a, "catch_action": ""}
           for k, a in enumerate(["clench", "clench", "pinch", "poke"])]
STIMULI += [{"stimulus_id": "catch0", "predicted_action": "clench", "catch_action": "palm"}]


def verdict_file(folder, rows):
    folder.mkdir(exist_ok=True)
    (folder / "v.csv").write_text("stimulus_id,annotator,action,created_at\n"
                                  + "".join(f"{s},{who},{a},2026-01-01T00:00:00Z\n" for s, who, a in rows))


def test_verdicts_are_scored_against_chance_after_dropping_catch_failures(tmp_path):
    rows = []
    for who in ("ann", "bob", "cat"):
        rows += [(s["stimulus_id"], who, s["predicted_action"]) for s in STIMULI[:3]] + [("s003", who, "palm")]
        rows.append(("catch0", who, "palm"))
    rows += [(s["stimulus_id"], "eve", "pinch") for s in STIMULI[:4]] + [("catch0", "eve", "poke")]
    verdict_file(tmp_path / "r", rows)
    m = sheet.score_verdicts(FakeCtx(tmp_path / "r"), STIMULI)
    assert m["human_eval_annotators"] == 4 and m["human_eval_annotators_kept"] == 3
    assert m["human_eval_accuracy"] == pytest.approx(0.75)
    assert m["human_eval_clench_accuracy"] == 1.0 and m["human_eval_poke_accuracy"] == 0.0
    assert 0 < m["human_eval_p_value"] < 1


def test_no_verdicts_means_no_human_evaluation_figures(tmp_path):
    m = sheet.score_verdicts(FakeCtx(tmp_path / "missing"), STIMULI)
    assert m["human_eval_verdicts"] == 0 and "human_eval_accuracy" not in m
    assert m["sheet_stimuli"] == 4 and m["sheet_catch_trials"] == 1


@pytest.mark.parametrize("row, message", [
    (("s999", "ann", "pinch"), r"v\.csv: line 2: field 'stimulus_id' = 's999' is not on this sheet"),
    (("s000", "", "pinch"), r"v\.csv: line 2: field 'annotator' is empty"),
    (("s000", "ann", "grab"), r"v\.csv: line 2: field 'action' = 'grab'"),
])
def test_bad_verdict_rows_are_named_by_file_line_and_field(tmp_path, row, message):
    verdict_file(tmp_path / "r", [row])
    with pytest.raises(sheet.VerdictError, match=message):
        sheet.score_verdicts(FakeCtx(tmp_path / "r"), STIMULI)


def test_only_images_above_the_median_for_exactly_one_action_are_eligible():
    preds = [dict(zip(layout.HAND_ACTIONS, s)) for s in ([60, 10, 10, 10], [60, 60, 10, 10], [10, 10, 10, 10])]
    assert sheet.eligible(preds, np.array([50.0, 50, 50, 50])) == [0]


def noisy_object(seed, size=64):
    """Random colours on a square, random scores: GrabCut's k-means start matters for some of them."""
    rng = np.random.default_rng(seed)
    rgb = np.full((size, size, 3), 255, np.uint8)
    rgb[8:56, 8:56] = rng.integers(0, 255, (48, 48, 3))
    fg = np.zeros((size, size), bool)
    fg[8:56, 8:56] = True
    return rgb, fg, rng.uniform(0, 1, (size, size))


def test_grabcut_gives_the_same_mask_whatever_state_opencvs_rng_was_left_in():
    import cv2

    for seed in range(20):  # without the reset, 2 of these 20 masks depend on the RNG's state
        first = segment.grabcut(*noisy_object(seed), 0.5, 0.9, 2)
        cv2.setRNGSeed(12345 + seed)
        assert np.array_equal(segment.grabcut(*noisy_object(seed), 0.5, 0.9, 2), first), seed
