"""AffordPose: the JSON layout into ingest's artifact (labels, per-vertex affordances, mm and wxyz
conventions, object frame), and malformed records rejected naming file, record and field."""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from schemas import ingest as layout
from schemas.taxonomy import AFFORDANCE_ID
from stages.ingest.sources.common import split_by_fractions
from tests.importers import fixtures

TARGET = "mug/8501/8501_Handle-grasp/1.json"
RECORD = "8501_Handle-grasp/1"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("affordpose")
    root = fixtures.write_affordpose(base / "AffordPose")
    return fixtures.run_ingest(base / "store", f"affordpose:{root}"), base


def test_samples_keep_their_labels_ids_and_the_graspit_hand(imported):
    art, _ = imported
    samples = pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
    assert len(samples) == 5 and {s["hand_model"] for s in samples} == {"graspit16"}
    assert sorted(s["label"] for s in samples) == sorted([AFFORDANCE_ID["Handle-grasp"]] * 2
                                                         + [AFFORDANCE_ID["Wrap-grasp"]]
                                                         + [AFFORDANCE_ID["Twist"]] * 2)
    assert {s["pool"] for s in samples} == {"labelled"} and all(s["contact"] for s in samples)
    assert "affordpose-8501-Handle-grasp-1" in {s["sample_id"] for s in samples}
    pose = json.loads(samples[0]["hand_pose_json"])
    assert len(pose["dofs"]) == 16 and pose["source_record"]["file"].endswith(".json")
    objects = pq.read_table(art / layout.OBJECTS_TABLE).to_pylist()
    assert {o["object_id"]: o["split"] for o in objects} == {
        "affordpose-mug-8501": split_by_fractions("8501", (0.6, 0.2, 0.2)),
        "affordpose-bottle-3415": split_by_fractions("3415", (0.6, 0.2, 0.2))}


def test_per_vertex_affordance_ids_become_point_labels_and_parts(imported):
    art, _ = imported
    points, labels = np.load(art / layout.OBJECT_POINTS), np.load(art / layout.OBJECT_POINT_LABEL)
    assert points.shape == (2, 1024, 3) and labels.shape == (2, 1024)
    z = points[..., 2]
    assert (labels[z > 0.035] == 1).all() and (labels[z < -0.055] == 5).all() and (labels[np.abs(z) < 0.005] == 0).all()
    obj = pq.read_table(art / layout.OBJECTS_TABLE).to_pylist()[0]
    assert json.loads(obj["part_names_json"]) == ["Null", "Handle-grasp", "Wrap-grasp"]
    assert json.loads(obj["part_affordances_json"]) == [[], [1], [5]]


def test_millimetre_translations_and_wxyz_quaternions_land_in_the_object_frame(tmp_path, imported):
    art, _ = imported
    quat = np.array([0.8, 0.2, -0.4, 0.4])
    root = fixtures.write_affordpose(tmp_path / "posed", obj_trans_mm=(120.0, -40.0, 300.0),
                                     obj_quat=tuple(quat / np.linalg.norm(quat)))
    posed = fixtures.run_ingest(tmp_path / "store", f"affordpose:{root}")
    for shard in range(2):
        a = np.load(art / layout.HAND_POINTS.format(shard=shard))
        b = np.load(posed / layout.HAND_POINTS.format(shard=shard))
        # the file's 6 decimals shift face areas slightly: a rare point lands on a neighbouring face
        assert (np.abs(a - b).max(-1) < 1e-5).mean() > 0.99
    for s, t in zip(*(pq.read_table(x / layout.SAMPLES_TABLE).to_pylist() for x in (art, posed))):
        p, q = json.loads(s["hand_pose_json"]), json.loads(t["hand_pose_json"])
        assert np.allclose(p["root_trans"], q["root_trans"], atol=1e-5)
        assert np.allclose(p["root_quat_wxyz"], q["root_quat_wxyz"], atol=1e-5)
        assert np.linalg.norm(np.array(q["root_trans"]) - np.array([0.06, 0.0, 0.02])) < 0.03   # metres, object frame


def test_unlabelled_role_seals_the_labels(tmp_path):
    root = fixtures.write_affordpose(tmp_path / "AffordPose")
    art = fixtures.run_ingest(tmp_path / "store", f"affordpose:{root}@unlabelled")
    samples = pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
    assert {s["label"] for s in samples} == {layout.UNLABELLED}
    truth = layout.sealed_truth(art, "test: sealed labels of an unlabelled AffordPose")
    assert sorted(truth.values()) == [1, 1, 5, 6, 6]


def _edit(key, fn):
    def mutate(data):
        data[key] = fn(data[key])
        return data
    return mutate


def _drop(key):
    def mutate(data):
        del data[key]
        return data
    return mutate


def _mesh_scale(factor):
    def scale(line):
        if not line.startswith("v "):
            return line
        fields = line.split()
        return "v " + " ".join(f"{float(x) * factor:.6f}" for x in fields[1:4]) + f" {fields[4]}\n"

    return _edit("object_mesh", lambda lines: [scale(line) for line in lines])


MALFORMED = {
    "missing key": (_drop("dofs"), "dofs"),
    "wrong shape": (_edit("dofs", lambda d: d[:15]), "dofs"),
    "NaN": (_edit("rhand_trans", lambda t: [float("nan"), t[1], t[2]]), "rhand_trans"),
    "translation in metres, not mm": (_edit("rhand_trans", lambda t: [x / 1000 for x in t]), "rhand_trans"),
    "mesh in millimetres": (_mesh_scale(1000.0), "object_mesh"),
    "empty mesh": (_edit("object_mesh", lambda lines: [line for line in lines if not line.startswith("f ")]),
                   "object_mesh"),
    "unknown category": (_edit("class_name", lambda c: "spaceship"), "class_name"),
    "unknown affordance": (_edit("afford_name", lambda a: "Juggle"), "afford_name"),
    "affordance disagrees with folder": (_edit("afford_name", lambda a: "Press"), "afford_name"),
    "not a unit quaternion": (_edit("rhand_quat", lambda q: [2 * x for x in q]), "rhand_quat"),
    "label 2 on a vertex": (_edit("object_mesh", lambda lines: [line.rsplit(" ", 1)[0] + " 2\n"
                                                                if line.startswith("v ") else line
                                                                for line in lines]), "object_mesh"),
    "hand mesh of another hand": (_edit("rhand_mesh",
                                        lambda lines: [line for line in lines if line.startswith("v ")][:778]
                                        + [line for line in lines if line.startswith("f ")][:700]), "rhand_mesh"),
    "face out of range": (_edit("object_mesh", lambda lines: lines + ["f 1 2 99999\n"]), "object_mesh"),
    "unparsable vertex": (_edit("object_mesh", lambda lines: ["v 0.1 abc 0.2 0\n"] + lines), "object_mesh"),
    "truncated file": ("truncate", "(file)"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_record_is_rejected_naming_file_record_and_field(tmp_path, case):
    mutate, field = MALFORMED[case]
    root = fixtures.write_affordpose(tmp_path / "AffordPose")
    target = root / TARGET
    if mutate == "truncate":
        target.write_text(target.read_text()[:5000])
    else:
        target.write_text(json.dumps(mutate(json.loads(target.read_text()))))
    message = fixtures.refused(tmp_path / "store", f"affordpose:{root}")
    assert str(target) in message and f"record {RECORD}" in message and f"field {field!r}" in message, message
