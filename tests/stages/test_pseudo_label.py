"""pseudo_label: the 3σ rule, verdict files, the joint cloud, the classifier, and the stage on a toy world."""
import csv
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from hoi.models.grasp_classifier import CHANNELS, HAND_SCALE_M, PointBertClassifier, canonicalise, sample_and_group
from pipeline.progress import Logger
from schemas import pseudo_label as layout
from schemas.ingest import UNLABELLED
from schemas.taxonomy import AFFORDANCES, NUM_CLASSES
from stages.pseudo_label import cloud, filtering, verdicts
from stages.pseudo_label.params import PseudoLabelParams
from tests.stages.toy_ingest import CLASSES, TOY, make_toy_ingest, run_stage


def one_hot_probs(predicted, confidence):
    probs = np.full((len(predicted), NUM_CLASSES), 0.0)
    probs[np.arange(len(predicted)), predicted] = confidence
    return probs


# -- the confidence rule --------------------------------------------------------------------------

def test_sigma_rule_threshold_is_mean_minus_k_std_of_correct_val_confidences_per_class():
    conf = np.array([0.9, 0.8, 0.7, 0.95, 0.99, 0.3])
    predicted = np.array([1, 1, 1, 5, 5, 1])
    truth = np.array([1, 1, 1, 5, 5, 5])  # the last one is wrong: it does not count
    limits = filtering.thresholds(PseudoLabelParams(min_val_per_class=2), NUM_CLASSES, one_hot_probs(predicted, conf),
                                  truth)
    assert limits[1].source == "class" and limits[1].n == 3
    assert limits[1].value == pytest.approx(0.8 - 3 * 0.1)
    assert limits[5].value == pytest.approx(0.97 - 3 * np.std([0.95, 0.99], ddof=1))


def test_classes_without_enough_val_predictions_use_the_pooled_statistics_then_the_fallback():
    conf, predicted = np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 1, 1, 5])
    params = PseudoLabelParams(min_val_per_class=3, fallback_threshold=0.77)
    limits = filtering.thresholds(params, NUM_CLASSES, one_hot_probs(predicted, conf), predicted)
    pooled = np.mean(conf) - 3 * np.std(conf, ddof=1)
    assert limits[1].source == "class"
    assert limits[5].source == limits[0].source == "pooled" and limits[5].value == pytest.approx(pooled)
    few = filtering.thresholds(params, NUM_CLASSES, one_hot_probs(predicted[:2], conf[:2]), predicted[:2])
    assert {t.source for t in few} == {"fallback"} and {t.value for t in few} == {0.77}


def test_accept_compares_each_prediction_with_its_own_class_threshold():
    limits = [filtering.Threshold(0.5, "fixed", 0)] * NUM_CLASSES
    limits[3] = filtering.Threshold(0.95, "class", 5)
    probs = one_hot_probs(np.array([3, 3, 4]), np.array([0.9, 0.96, 0.6]))
    assert filtering.accept(probs, limits).tolist() == [False, True, True]


def test_rule_all_accepts_everything_and_rule_fixed_uses_its_threshold():
    probs = one_hot_probs(np.array([0, 2]), np.array([0.11, 0.5]))
    everything = filtering.thresholds(PseudoLabelParams(rule="all"), NUM_CLASSES, probs, np.array([0, 2]))
    assert filtering.accept(probs, everything).all()
    fixed = filtering.thresholds(PseudoLabelParams(rule="fixed", fixed_threshold=0.4), NUM_CLASSES, probs,
                                 np.array([0, 2]))
    assert filtering.accept(probs, fixed).tolist() == [False, True]


def test_unknown_rule_is_refused_with_the_value():
    with pytest.raises(ValueError, match="'5sigma'"):
        PseudoLabelParams(rule="5sigma")


def test_wilson_interval_matches_the_textbook_values():
    assert verdicts.wilson(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert verdicts.wilson(0, 0) == (0.0, 1.0)
    assert verdicts.wilson(5, 5)[1] == 1.0


# -- verdict files ----------------------------------------------------------------------------------

SHEET = {"mug-u000-001": 1, "mug-u000-002": 5, "pot-u001-000": 7}
HEADER = "sample_id,verdict,corrected_label,annotator,created_at\n"


def write(tmp_path, text, name="round-1.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_verdict_file_rows_are_read_with_names_or_ids_and_unreviewed_rows_skipped(tmp_path):
    path = write(tmp_path, HEADER + "mug-u000-001,correct,,ann,2026-12-13T10:00:00Z\n"
                                    "mug-u000-002,wrong,Support,ann,\n"
                                    "pot-u001-000,,,,\n")
    rows = verdicts.read_round(path, SHEET)
    assert [(v.sample_id, v.verdict, v.corrected_label) for v in rows] == [
        ("mug-u000-001", "correct", None), ("mug-u000-002", "wrong", 7)]
    assert verdicts.parse_label("9") == 9 and verdicts.parse_label("wrap-grasp") == 5


@pytest.mark.parametrize("body, line, field, words", [
    ("nope-000,correct,,ann,\n", 2, "sample_id", "not on this round's sheet"),
    ("mug-u000-001,correct,,ann,\nmug-u000-001,wrong,,ann,\n", 3, "sample_id", "duplicated (first on line 2)"),
    ("mug-u000-001,wrong,Grab,ann,\n", 2, "corrected_label", "'Grab' is not a class"),
    ("mug-u000-001,wrong,12,ann,\n", 2, "corrected_label", "'12' is not a class"),
    ("mug-u000-001,wrong,Handle-grasp,ann,\n", 2, "corrected_label", "the predicted class itself"),
    ("mug-u000-001,correct,Press,ann,\n", 2, "corrected_label", "only a 'wrong' verdict"),
    ("mug-u000-001,maybe,,ann,\n", 2, "verdict", "'maybe'"),
    ("mug-u000-001,correct,,,\n", 2, "annotator", "empty"),
    ("mug-u000-001,correct,,ann,yesterday\n", 2, "created_at", "ISO 8601"),
])
def test_malformed_verdict_rows_name_the_file_line_and_field(tmp_path, body, line, field, words):
    path = write(tmp_path, HEADER + body)
    with pytest.raises(verdicts.VerdictError) as e:
        verdicts.read_round(path, SHEET)
    message = str(e.value)
    assert message.startswith(f"{path}: line {line}: field '{field}'") and words in message


def test_verdict_file_without_a_required_column_is_refused(tmp_path):
    path = write(tmp_path, "sample_id,verdict\nmug-u000-001,correct\n")
    missing = r"line 1: missing column\(s\) corrected_label, annotator, created_at"
    with pytest.raises(verdicts.VerdictError, match=missing):
        verdicts.read_round(path, SHEET)


def test_verdict_folder_lists_rounds_and_refuses_other_csv_names(tmp_path):
    assert verdicts.find_rounds(tmp_path / "absent") == {}
    write(tmp_path, HEADER, "round-2.csv")
    (tmp_path / "README.md").write_text("notes")
    assert verdicts.find_rounds(tmp_path) == {2: tmp_path / "round-2.csv"}
    write(tmp_path, HEADER, "round-two.csv")
    with pytest.raises(verdicts.VerdictError, match="round-two.csv: not a verdict file name"):
        verdicts.find_rounds(tmp_path)


# -- the joint cloud and the classifier ---------------------------------------------------------------

def test_canonical_frame_is_object_centred_and_scaled_with_hand_and_contact_channels():
    rng = np.random.default_rng(0)
    obj, hand = rng.normal(size=(100, 3)) * 0.05, rng.normal(size=(50, 3)) * 0.02 + 0.1
    a = canonicalise(obj, hand, np.eye(3))
    moved = canonicalise(obj + 7, hand + 7, np.eye(3))
    scaled = canonicalise(obj * 3, hand * 3, np.eye(3))
    assert a.shape == (150, CHANNELS) and np.allclose(a, moved, atol=1e-5)
    assert np.allclose(a[:, :4], scaled[:, :4], atol=1e-5)          # geometry is scale-free...
    assert (scaled[:, 4] <= a[:, 4] + 1e-6).all()                   # ...contact is metric: farther apart, less
    assert np.abs(a[:100, :3]).max() <= 1 + 1e-6 and a[:100, 3].sum() == 0 and a[100:, 3].all()


def test_hand_frame_channels_show_the_hand_shape_wherever_the_hand_is():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(2)
    obj, hand = rng.normal(size=(100, 3)) * 0.05, rng.normal(size=(50, 3)) * 0.03 + 0.1
    rotation = Rotation.random(random_state=3).as_matrix()   # the hand's axes in the object frame
    shape = (np.concatenate([obj, hand]) - hand.mean(0)) @ rotation   # both clouds in the hand's frame
    turn = Rotation.from_euler("z", 70, degrees=True).as_matrix()
    here = canonicalise(obj, hand, rotation)
    moved = canonicalise(obj, (hand - 0.1) @ turn.T + 0.2, turn @ rotation)   # same hand, placed elsewhere
    assert np.allclose(here[:, 5:], shape / HAND_SCALE_M, atol=1e-5)
    assert np.allclose(here[100:, 5:], moved[100:, 5:], atol=1e-5) and not np.allclose(here[100:, :3], moved[100:, :3])


def test_root_rotation_reads_each_hand_models_convention():
    from scipy.spatial.transform import Rotation

    from hoi.hands import hand_model

    R = Rotation.from_euler("xyz", [10, -40, 75], degrees=True)
    x, y, z, w = R.as_quat()
    poses = {"shadowhand": {"root_trans": [0, 0, 0], "root_rot": R.as_matrix().reshape(-1).tolist(), "q": [0] * 24},
             "mano": {"global_orient": R.as_rotvec().tolist(), "hand_pose": [0] * 45, "betas": [0] * 10,
                      "transl": [0, 0, 0]},
             "graspit16": {"root_trans": [0, 0, 0], "root_quat_wxyz": [w, x, y, z], "dofs": [0] * 16}}
    for name, pose in poses.items():
        assert np.allclose(hand_model(name).root_rotation(pose), R.as_matrix(), atol=1e-6), name
    with pytest.raises(ValueError, match="field 'global_orient' has 2 values"):
        hand_model("mano").root_rotation({**poses["mano"], "global_orient": [0, 1]})


def test_contact_channel_marks_the_touching_points_of_both_clouds():
    obj = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    hand = np.array([[0.1, 0.001, 0], [0.5, 0.5, 0]])     # one point 1 mm off the middle object point
    contact = canonicalise(obj, hand, np.eye(3))[:, 4]
    assert contact[1] > 0.9 and contact[3] > 0.9                     # the touching pair
    assert (contact[[0, 2, 4]] < 1e-3).all()                         # everything ≥ 10 cm away


def test_sampling_and_grouping_have_point_bert_shapes_and_are_deterministic():
    cloud_ = np.random.default_rng(1).normal(size=(500, 4)).astype(np.float32)
    sampled, groups, centres = sample_and_group(cloud_, 128, 16, 8)
    assert sampled.shape == (128, 4) and groups.shape == (16, 8, 4) and centres.shape == (16, 3)
    assert np.allclose(groups[:, 0, :3], 0)  # each centre is its own nearest neighbour
    again = sample_and_group(cloud_, 128, 16, 8)
    assert all(np.array_equal(x, y) for x, y in zip((sampled, groups, centres), again))


def test_classifier_gives_logits_per_class_and_ignores_the_order_of_groups():
    torch.manual_seed(0)
    sizes = {k: TOY[k] for k in ("width", "depth", "heads", "token_hidden", "head_hidden")}
    model = PointBertClassifier.from_params(PseudoLabelParams(**sizes), NUM_CLASSES).eval()
    groups, centres = torch.randn(3, 8, 8, CHANNELS), torch.randn(3, 8, 3)
    order = torch.randperm(8)
    with torch.no_grad():
        logits = model(groups, centres)
        assert logits.shape == (3, NUM_CLASSES)
        assert torch.allclose(logits, model(groups[:, order], centres[:, order]), atol=1e-5)


# -- the stage on a toy world ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("toy")
    ingest = make_toy_ingest(tmp / "ingest")
    out, metrics = run_stage(tmp, ingest, tmp / "no-reviews")
    return tmp, ingest, out, metrics


def test_stage_writes_a_label_for_every_sample_in_the_contract(toy):
    _, ingest, out, _ = toy
    table = pq.read_table(out / layout.LABELS_TABLE)
    assert table.column_names == list(layout.LABEL_COLUMNS)
    samples = pq.read_table(ingest / "samples/samples.parquet").to_pylist()
    labels = layout.read_labels(out)
    assert list(labels) == [s["sample_id"] for s in samples]
    for s in samples:
        label, status = labels[s["sample_id"]]
        assert status in layout.STATUSES
        if s["pool"] == "labelled":
            assert (label, status) == (s["label"], "labelled")
        else:
            assert (status == "unresolved") == (label == -1)


def test_toy_classes_are_learnt_and_accepted_labels_are_measured_against_the_truth(toy):
    _, _, out, m = toy
    assert m["accuracy_test"] >= 0.9
    assert m["accepted"] + m["unresolved"] == m["unlabelled"] == 24
    assert m["coverage"] == pytest.approx(m["accepted"] / 24) and m["accepted"] > 0
    assert 0 <= m["precision_accepted"] <= 1 and m["baseline_accept_all_coverage"] == 1.0
    rounds = json.loads((out / layout.ROUNDS).read_text())
    assert len(rounds["rounds"]) == m["rounds"] and rounds["stop"]
    for t in rounds["rounds"][0]["thresholds"]:
        assert m[f"round1_threshold_class{t['class']}"] == t["value"]
        assert t["source"] in filtering.SOURCES
    sources = {t["source"] for t in rounds["rounds"][0]["thresholds"] if t["class"] not in CLASSES}
    assert sources <= {"pooled", "fallback"}
    assert (out / layout.CONFUSION_PNG).stat().st_size > 0


def test_each_round_writes_a_sheet_of_its_accepted_samples(toy):
    _, _, out, m = toy
    labels = layout.read_labels(out)
    first = list(csv.DictReader(open(out / layout.SHEET_CSV.format(round=1))))
    assert len(first) == min(TOY["sheet_size"], m["round1_accepted_new"])
    for row in first:
        label, status = labels[row["sample_id"]]
        assert status == "pseudo" and AFFORDANCES[label] == row["predicted_label"] and row["verdict"] == ""
    page = (out / layout.SHEET_HTML.format(round=1)).read_text()
    assert page.count('class="item"') == len(first) and page.count("data:image/png;base64,") == 2 * len(first)
    assert "http://" not in page and "https://" not in page


def test_verdicts_validate_correct_rename_wrong_and_drop_wrong_without_a_class(toy):
    tmp, ingest, out, _ = toy
    items = list(csv.DictReader(open(out / layout.SHEET_CSV.format(round=1))))
    assert len(items) >= 4
    reviews = tmp / "reviews"
    reviews.mkdir()
    def other(name):
        return next(a for a in AFFORDANCES if a != name)

    with open(reviews / "round-1.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(verdicts.COLUMNS)
        w.writerow([items[0]["sample_id"], "correct", "", "tester", "2026-12-13T10:00:00+00:00"])
        w.writerow([items[1]["sample_id"], "wrong", other(items[1]["predicted_label"]), "tester", ""])
        w.writerow([items[2]["sample_id"], "wrong", "", "tester", ""])
        w.writerow([items[3]["sample_id"], "unsure", "", "tester", ""])
    out2, m = run_stage(tmp, ingest, reviews, name="out-reviewed")
    labels = layout.read_labels(out2)
    assert labels[items[0]["sample_id"]][1] == "validated"
    assert labels[items[1]["sample_id"]] == (AFFORDANCES.index(other(items[1]["predicted_label"])), "corrected")
    assert labels[items[2]["sample_id"]] == (-1, "unresolved")
    assert labels[items[3]["sample_id"]][1] == "pseudo"
    assert (m["round1_verdicts_correct"], m["round1_verdicts_wrong"], m["round1_verdicts_unsure"]) == (1, 2, 1)
    assert m["round1_validated_precision"] == pytest.approx(1 / 3)
    assert (m["round1_wilson95_low"], m["round1_wilson95_high"]) == pytest.approx(verdicts.wilson(1, 3))


def test_verdicts_for_a_round_that_did_not_happen_are_an_error(toy):
    tmp, ingest, _, m = toy
    reviews = tmp / "late-reviews"
    reviews.mkdir()
    (reviews / f"round-{m['rounds'] + 1}.csv").write_text(HEADER)
    with pytest.raises(verdicts.VerdictError, match=f"there is no round {m['rounds'] + 1}"):
        run_stage(tmp, ingest, reviews, name="out-late")


def test_a_training_round_killed_midway_resumes_to_the_same_weights(tmp_path, toy):
    from pipeline.checkpoint import Checkpointer
    from stages.pseudo_label.train import train_round

    _, ingest, _, _ = toy
    params = PseudoLabelParams(**TOY)
    samples, rows = cloud.read_samples(ingest)
    cloud.group_all(samples, ingest, rows, params, Logger("test"))
    idx = samples.where("labelled", "train")
    data = samples.neighbourhoods[idx], samples.centres[idx], samples.label[idx]

    def fresh():
        torch.manual_seed(3)
        return PointBertClassifier.from_params(params, NUM_CLASSES)

    whole = fresh()
    straight = train_round(whole, *data, 4, params, Checkpointer(tmp_path / "a", 1000), 11, Logger("test"))
    assert straight["resumed_from_step"] == 0 and straight["final_loss"] is not None

    class Crash(Exception):
        pass

    class CrashingCheckpointer(Checkpointer):
        def save(self, step, *args, **kw):
            super().save(step, *args, **kw)
            if step == 5:
                raise Crash

    with pytest.raises(Crash):
        train_round(fresh(), *data, 4, params, CrashingCheckpointer(tmp_path / "b", 5), 11, Logger("test"))
    resumed = fresh()
    again = train_round(resumed, *data, 4, params, Checkpointer(tmp_path / "b", 5), 11, Logger("test"))
    for (name, a), b in zip(whole.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), name
    assert again["resumed_from_step"] == 5
    assert again["final_loss"] == straight["final_loss"]   # the last epoch's losses ride in the checkpoint

    # killed after the round's last checkpoint (before predicting): the rerun trains no step, and
    # reports the same final loss and the same weights
    after = fresh()
    last = train_round(after, *data, 4, params, Checkpointer(tmp_path / "a", 1000), 11, Logger("test"))
    assert last["resumed_from_step"] == last["steps"] == straight["steps"]
    assert {k: v for k, v in last.items() if k != "resumed_from_step"} == \
        {k: v for k, v in straight.items() if k != "resumed_from_step"}
    for (name, a), b in zip(whole.state_dict().items(), after.state_dict().values()):
        assert torch.equal(a, b), name


def test_adding_a_verdict_file_changes_the_stage_key(tmp_path):
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    def key():
        overrides = {"pseudo_label": {"reviews": str(tmp_path / "r")}}
        engine = Engine(load_dag(), Store(tmp_path / "store"), "tiny", overrides)
        return engine.plan("pseudo_label").key

    missing = key()
    (tmp_path / "r").mkdir()
    empty = key()
    (tmp_path / "r" / "round-1.csv").write_text(HEADER)
    assert len({missing, empty, key()}) == 3


def test_augmentation_turns_groups_and_centres_together_about_the_up_axis():
    from stages.pseudo_label.train import _augment

    torch.manual_seed(0)
    groups, centres = torch.randn(4, 8, 8, CHANNELS), torch.randn(4, 8, 3)
    params = PseudoLabelParams(augment_scale=0.0, augment_shift=0.0, augment_rotate=True)
    g, c = _augment(groups, centres, params)
    assert torch.allclose(g[..., 3], groups[..., 3]) and torch.allclose(c[..., 2], centres[..., 2])
    assert torch.allclose(g[..., :3].norm(dim=-1), groups[..., :3].norm(dim=-1), atol=1e-5)
    assert not torch.allclose(c, centres)
    # the same turn for a sample's groups and its centres: absolute positions rotate rigidly
    def distances(x):
        return (x[:, :, None] - x[:, None]).norm(dim=-1)

    before = (groups[..., :3] + centres[:, :, None]).reshape(4, -1, 3)
    after = (g[..., :3] + c[:, :, None]).reshape(4, -1, 3)
    assert torch.allclose(distances(before), distances(after), atol=1e-4)


def test_precision_counts_only_samples_whose_truth_is_known():
    from stages.pseudo_label.evaluate import precision

    truth = np.array([3, UNLABELLED, 5, UNLABELLED])
    assert precision(np.array([3, 1, 4, 2]), truth) == 0.5
    assert precision(np.array([1, 2]), np.array([UNLABELLED, UNLABELLED])) is None
