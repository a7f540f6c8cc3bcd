"""The hand-model abstraction: every imported sample's hand_pose_json is a valid pose of the hand model
it names, and a MANO pose stored in the object frame reproduces the stored keypoints."""
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from hoi.hands import HAND_MODELS, by_hand_model, hand_model
from hoi.mano import MANOLayer, MANOModel
from schemas import ingest as layout
from tests.importers import fixtures


@pytest.fixture(scope="module")
def combined(tmp_path_factory):
    base = tmp_path_factory.mktemp("hands")
    roots = [fixtures.write_affordpose(base / "AffordPose"), fixtures.write_oakink(base / "OakInk"),
             fixtures.write_grab(base / "GRAB"), fixtures.write_ho3d(base / "HO3D")]
    source = "+".join(f"{fmt}:{root}" for fmt, root in zip(("affordpose", "oakink", "grab", "ho3d"), roots))
    return fixtures.run_ingest(base / "store", source, ho3d_frame_stride=1)


def test_every_sample_is_a_valid_pose_of_its_hand_model(combined):
    samples = pq.read_table(combined / layout.SAMPLES_TABLE).to_pylist()
    groups = by_hand_model(samples)
    assert set(groups) == {"graspit16", "mano"}
    for name, members in groups.items():
        model = hand_model(name)
        vectors = np.stack([model.pose_vector(s["hand_pose_json"]) for s in members])
        assert vectors.shape == (len(members), model.pose_dim) and np.isfinite(vectors).all()
        assert np.allclose(model.pose_vector(model.pose_from_vector(vectors[0])), vectors[0])
        keypoints = np.stack([np.load(combined / layout.KEYPOINTS.format(shard=s["shard"]))[s["row"]] for s in members])
        assert np.isfinite(keypoints).all() == model.has_keypoints


def test_mano_poses_in_the_object_frame_reproduce_the_keypoints(combined, mano_file):
    layer = MANOLayer(MANOModel.load(mano_file), dtype=torch.float64)
    samples = [s for s in pq.read_table(combined / layout.SAMPLES_TABLE).to_pylist() if s["hand_model"] == "mano"]
    assert {s["sample_id"].split("-")[0] for s in samples} == {"oakink", "grab", "ho3d"}
    for s in samples:
        p = json.loads(s["hand_pose_json"])
        joints = layer(np.array([p["global_orient"]]), np.array([p["hand_pose"]]), np.array([p["betas"]]),
                       np.array([p["transl"]])).joints[0].numpy()
        stored = np.load(combined / layout.KEYPOINTS.format(shard=s["shard"]))[s["row"]]
        assert np.allclose(joints, stored, atol=1e-5), s["sample_id"]


def test_unknown_hand_model_and_bad_pose_are_named():
    with pytest.raises(ValueError, match="unknown hand model 'robotiq'"):
        hand_model("robotiq")
    with pytest.raises(ValueError, match="'betas' is missing"):
        HAND_MODELS["mano"].pose_vector({"global_orient": [0] * 3, "hand_pose": [0] * 45, "transl": [0] * 3})
