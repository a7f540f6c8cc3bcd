"""HO-3D: meta pickles in the OpenGL camera frame, Rodrigues object rotation, hand moved into the
object frame, the camera kept in OpenCV convention; malformed frames rejected by name."""
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoi.mano import MANOLayer, MANOModel
from schemas import ingest as layout
from tests.importers import fixtures

TARGET = "train/MC1/meta/0000.pkl"
RECORD = "MC1/0000"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("ho3d")
    root = fixtures.write_ho3d(base / "HO3D")
    return fixtures.run_ingest(base / "store", f"ho3d:{root}", ho3d_frame_stride=1), root


def test_frames_become_mano_samples_with_the_sequence_split(imported):
    art, _ = imported
    samples = {s["sample_id"]: s for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()}
    assert set(samples) == {"ho3d-train-MC1-0000", "ho3d-train-MC1-0001", "ho3d-test-SM1-0000"}
    assert samples["ho3d-test-SM1-0000"]["split"] == "test" and samples["ho3d-train-MC1-0000"]["split"] == "train"
    assert {s["category"] for s in samples.values()} == {"025_mug", "006_mustard_bottle"}


def test_hand_lands_in_the_object_frame_through_the_rodrigues_rotation(imported, mano_file):
    art, _ = imported
    layer = MANOLayer(MANOModel.load(mano_file), dtype=torch.float64)
    meta = fixtures.ho3d_meta("025_mug", 0)
    s = next(s for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
             if s["sample_id"] == "ho3d-train-MC1-0000")
    camera = layer(meta["handPose"][None, :3], meta["handPose"][None, 3:], meta["handBeta"][None],
                   meta["handTrans"][None])
    R = Rotation.from_rotvec(meta["objRot"][:, 0]).as_matrix()
    expected = (camera.joints[0].numpy() - meta["objTrans"]) @ R           # x_o = Rᵀ (x_c − t)
    keypoints = np.load(art / layout.KEYPOINTS.format(shard=s["shard"]))[s["row"]]
    assert np.allclose(keypoints, expected, atol=1e-5)


def test_camera_is_kept_in_opencv_convention(imported):
    art, _ = imported
    meta = fixtures.ho3d_meta("025_mug", 0)
    s = next(s for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
             if s["sample_id"] == "ho3d-train-MC1-0000")
    src = json.loads(s["hand_pose_json"])["source_record"]
    T = np.array(src["camera_from_object_opencv"])
    origin = T[:3, 3]
    assert origin[2] > 0 and np.allclose(origin, meta["objTrans"] * [1, -1, -1])   # in front of an OpenCV camera
    u, v, w = np.array(src["camMat"]) @ origin
    assert 0 < u / w < 640 and 0 < v / w < 480


class RunsCommand:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


def _meta(**change):
    def write(root):
        meta = fixtures.ho3d_meta("025_mug", 0)
        for k, v in change.items():
            if v is None:
                del meta[k]
            else:
                meta[k] = v
        fixtures.dump_pickle(root / TARGET, meta)
    return write


def _truncate(root):
    (root / TARGET).write_bytes((root / TARGET).read_bytes()[:80])


MALFORMED = {
    "missing key": (_meta(handBeta=None), TARGET, "handBeta"),
    "wrong shape": (_meta(handPose=np.zeros(45)), TARGET, "handPose"),
    "NaN": (_meta(objTrans=np.array([0.0, np.nan, -0.5])), TARGET, "objTrans"),
    "object in millimetres": (_meta(objTrans=np.array([50.0, -20.0, -500.0])), TARGET, "objTrans"),
    "OpenCV frame": (_meta(objTrans=np.array([0.05, 0.02, 0.5])), TARGET, "objTrans"),
    "unknown object": (_meta(objName="999_spaceship"), TARGET, "objName"),
    "rotation matrix for Rodrigues": (_meta(objRot=np.eye(3)), TARGET, "objRot"),
    "camera matrix shape": (_meta(camMat=np.eye(4)), TARGET, "camMat"),
    "hand in millimetres": (_meta(handTrans=np.array([20.0, 0.0, -500.0])), TARGET, "handTrans"),
    "hand far from the object": (_meta(handTrans=np.array([1.0, 1.0, -2.0])), TARGET, "handTrans"),
    "truncated file": (_truncate, TARGET, "(pickle)"),
    "code in the pickle": (lambda root: fixtures.dump_pickle(root / TARGET, {"handPose": RunsCommand(root / "pwned")}),
                           TARGET, "(pickle)"),
    "missing YCB model": (lambda root: (root / "models/025_mug/textured_simple.obj").unlink(), TARGET, "objName"),
    "empty YCB model": (lambda root: (root / "models/025_mug/textured_simple.obj").write_text("# empty\n"),
                        "models/025_mug/textured_simple.obj", "mesh"),
}
RECORDS = {"empty YCB model": "025_mug"}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_frame_is_rejected_naming_file_record_and_field(tmp_path, case):
    mutate, file, field = MALFORMED[case]
    root = fixtures.write_ho3d(tmp_path / "HO3D")
    mutate(root)
    message = fixtures.refused(tmp_path / "store", f"ho3d:{root}", ho3d_frame_stride=1)
    assert str(root / file) in message, message
    assert f"record {RECORDS.get(case, RECORD)}" in message and f"field {field!r}" in message, message
    assert not (root / "pwned").exists()
