"""GRAB: sequences read without np.load(allow_pickle=True), grasp frames chosen by contact, 24-PCA
hand, the transposed object rotation, the object split; malformed sequences rejected by name."""
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoi.mano import MANOLayer, MANOModel
from schemas import ingest as layout
from tests.importers import fixtures

TARGET = "s1/mug_drink_1.npz"
RECORD = "s1/mug_drink_1"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("grab")
    root = fixtures.write_grab(base / "GRAB")
    return fixtures.run_ingest(base / "store", f"grab:{root}"), root


def test_grasp_frames_are_contact_frames_spread_over_the_hold(imported):
    art, _ = imported
    samples = pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
    by_seq = {}
    for s in samples:
        src = json.loads(s["hand_pose_json"])["source_record"]
        by_seq.setdefault(src["file"], []).append(src["frame"])
    assert set(by_seq) == {"s1/mug_drink_1.npz", "s1/apple_eat_1.npz", "s2/mug_pass_1.npz"}
    for frames in by_seq.values():
        assert 1 <= len(frames) <= 4 and min(frames) >= 100               # the hand reaches the object at frame ~120
        assert all(b - a >= 30 for a, b in zip(sorted(frames), sorted(frames)[1:]))
    assert all(s["contact"] for s in samples)
    assert {s["split"] for s in samples if s["category"] == "mug"} == {"test"}
    assert {s["split"] for s in samples if s["category"] == "apple"} == {"val"}


def test_pca_pose_and_transposed_object_rotation(imported, mano_file):
    art, root = imported
    layer = MANOLayer(MANOModel.load(mano_file), dtype=torch.float64)
    seq = fixtures.grab_sequence()
    s = next(s for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
             if json.loads(s["hand_pose_json"])["source_record"]["file"] == TARGET)
    pose = json.loads(s["hand_pose_json"])
    f = pose["source_record"]["frame"]
    hand = seq["rhand"].item()["params"]
    assert np.allclose(pose["hand_pose"], hand["hand_pose"][f] @ layer.components[:24].numpy(), atol=1e-6)
    world = layer(hand["global_orient"][f:f + 1], hand["hand_pose"][f:f + 1], None,
                  hand["transl"][f:f + 1]).joints[0].numpy()
    obj = seq["object"].item()["params"]
    R = Rotation.from_rotvec(obj["global_orient"][f]).as_matrix()
    expected = (world - obj["transl"][f]) @ R.T          # rows: x = v R + t, so v = (x − t) Rᵀ
    keypoints = np.load(art / layout.KEYPOINTS.format(shard=s["shard"]))[s["row"]]
    assert np.allclose(keypoints, expected, atol=1e-5)


def test_subject_template_becomes_fitted_betas(tmp_path, mano_file):
    root = fixtures.write_grab(tmp_path / "GRAB")
    model = MANOModel.load(mano_file)
    betas = np.linspace(-2, 2, 10)
    template = model.v_template + model.shapedirs @ betas
    out = root / "tools/subject_meshes/male/s1_rhand.ply"
    out.parent.mkdir(parents=True)
    trimesh.Trimesh(template, model.f, process=False).export(out)
    art = fixtures.run_ingest(tmp_path / "store", f"grab:{root}")
    for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist():
        pose = json.loads(s["hand_pose_json"])
        assert np.allclose(pose["betas"], betas, atol=1e-4) and pose["source_record"]["template_fit_rms_m"] < 1e-6


class RunsCommand:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


def _hand(key, fn):
    def mutate(seq):
        rhand = seq["rhand"].item()
        rhand["params"][key] = fn(rhand["params"][key])
        seq["rhand"] = np.array(rhand, dtype=object)
        return seq
    return mutate


def _object(key, fn):
    def mutate(seq):
        obj = seq["object"].item()
        obj["params"][key] = fn(obj["params"][key])
        seq["object"] = np.array(obj, dtype=object)
        return seq
    return mutate


def _set(key, value):
    def mutate(seq):
        if value is None:
            del seq[key]
        else:
            seq[key] = value
        return seq
    return mutate


def _nan(a):
    a = a.copy()
    a[5, 1] = np.nan
    return a


def _no_frames(seq):
    """Every per-frame array of the hand and the object cut to zero frames."""
    def empty(a):
        return a[:0]

    for edit in (_hand("global_orient", empty), _hand("hand_pose", empty), _hand("transl", empty),
                 _object("global_orient", empty), _object("transl", empty)):
        seq = edit(seq)
    return seq


MALFORMED = {
    "missing key": (_set("rhand", None), "rhand"),
    "wrong shape": (_hand("hand_pose", lambda a: np.zeros((len(a), 45))), "rhand.params.hand_pose"),
    "NaN": (_hand("transl", _nan), "rhand.params.transl"),
    "translation in millimetres": (_hand("transl", lambda a: a * 1000), "rhand.params.transl"),
    "object frames do not match": (_object("transl", lambda a: a[:-1]), "object.params.transl"),
    "no frames": (_no_frames, "rhand.params.global_orient"),
    "object name disagrees with the file": (_set("obj_name", np.array("banana")), "obj_name"),
    "wrong frame rate": (_set("framerate", np.array(30.0)), "framerate"),
    "not a dict": (_set("rhand", np.zeros(3)), "rhand"),
    "code in the pickle": (lambda seq: _set("object", np.array(RunsCommand("/nonexistent/pwned"), dtype=object))(seq),
                           "(pickle)[object]"),
    "missing params": (_set("object", np.array({"object_mesh": "x.ply"}, dtype=object)), "params"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_sequence_is_rejected_naming_file_record_and_field(tmp_path, case):
    mutate, field = MALFORMED[case]
    root = fixtures.write_grab(tmp_path / "GRAB")
    np.savez(root / TARGET, **mutate(fixtures.grab_sequence()))
    message = fixtures.refused(tmp_path / "store", f"grab:{root}")
    assert str(root / TARGET) in message and f"record {RECORD}" in message and f"field {field!r}" in message, message


def test_truncated_file_unknown_object_and_empty_mesh_are_rejected(tmp_path):
    root = fixtures.write_grab(tmp_path / "GRAB")
    path = root / TARGET
    path.write_bytes(path.read_bytes()[:300])
    message = fixtures.refused(tmp_path / "a", f"grab:{root}")
    assert str(path) in message and f"record {RECORD}" in message and "field '(pickle)'" in message

    root = fixtures.write_grab(tmp_path / "GRAB2")
    np.savez(root / "s1/spaceship_fly_1.npz", **fixtures.grab_sequence(obj="spaceship"))
    message = fixtures.refused(tmp_path / "b", f"grab:{root}")
    assert "spaceship_fly_1.npz" in message and "record s1/spaceship_fly_1" in message and "unknown object" in message

    root = fixtures.write_grab(tmp_path / "GRAB3")
    (root / "tools/object_meshes/contact_meshes/mug.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    message = fixtures.refused(tmp_path / "c", f"grab:{root}")
    assert "mug.ply" in message and "record mug" in message and "field 'mesh'" in message
