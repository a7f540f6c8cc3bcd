"""MANO: the model file through the restricted loader, and the LBS layer against hand-computed poses."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoi.mano import FINGERTIP_VERTICES, JOINT_ORDER, MANOLayer, MANOModel, MANOModelMissing, model_path, reframe
from tests.importers import fixtures


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return MANOModel.load(fixtures.write_mano(tmp_path_factory.mktemp("m") / "MANO_RIGHT.pkl"))


@pytest.fixture(scope="module")
def layer(model):
    return MANOLayer(model, dtype=torch.float64)


def pose(layer, global_orient=None, hand_pose=None, betas=None, transl=None, **kw):
    go = np.zeros((1, 3)) if global_orient is None else np.atleast_2d(global_orient)
    hp = np.zeros((1, 45)) if hand_pose is None else np.atleast_2d(hand_pose)
    out = layer(go, hp, None if betas is None else np.atleast_2d(betas),
                None if transl is None else np.atleast_2d(transl), **kw)
    return out.vertices[0].numpy(), out.joints[0].numpy(), out.rest_joints[0].numpy()


def shaped(model, betas):
    v = model.v_template + model.shapedirs @ betas
    return v, model.J_regressor @ v


def test_loads_the_chumpy_model_with_778_vertices_and_16_joints(model):
    assert model.v_template.shape == (778, 3) and model.J_regressor.shape == (16, 778)
    assert model.parents == tuple(fixtures.MANO_PARENTS)


def test_zero_pose_is_the_shaped_template_plus_translation(model, layer):
    betas, t = np.linspace(-1, 1, 10), np.array([0.1, -0.2, 0.3])
    v, joints, rest = pose(layer, betas=betas, transl=t)
    v_shaped, J = shaped(model, betas)
    assert np.allclose(v, v_shaped + t, atol=1e-10)
    assert np.allclose(joints[0], J[0] + t) and np.allclose(rest, J)


def test_root_rotation_turns_the_rigid_hand_about_the_wrist(model, layer):
    aa, t = np.array([0.3, -1.1, 0.7]), np.array([0.01, 0.02, 0.03])
    v, joints, _ = pose(layer, global_orient=aa, transl=t)
    R = Rotation.from_rotvec(aa).as_matrix()
    v_shaped, J = shaped(model, np.zeros(10))
    assert np.allclose(v, (v_shaped - J[0]) @ R.T + J[0] + t, atol=1e-10)   # no correctives: only the root turned


def test_one_finger_joint_matches_hand_computed_skinning(model, layer):
    k, aa = 1, np.array([0.0, 0.0, 0.8])          # index finger base
    hand_pose = np.zeros(45)
    hand_pose[3 * (k - 1):3 * k] = aa
    v, joints, _ = pose(layer, hand_pose=hand_pose)
    v_shaped, J = shaped(model, np.zeros(10))
    R = Rotation.from_rotvec(aa).as_matrix()
    feature = np.zeros((15, 3, 3))
    feature[k - 1] = R - np.eye(3)
    v_posed = v_shaped + model.posedirs @ feature.reshape(-1)
    moved = {k, 2, 3}                              # the index chain below joint 1
    turned = (v_posed - J[k]) @ R.T + J[k]
    w_moved = model.weights[:, sorted(moved)].sum(1, keepdims=True)
    expected = w_moved * turned + (1 - w_moved) * v_posed
    assert np.allclose(v, expected, atol=1e-10)
    index_tip = JOINT_ORDER.index(17)
    assert np.allclose(joints[index_tip], v[FINGERTIP_VERTICES[1]])
    assert np.allclose(joints[JOINT_ORDER.index(2)], (J[2] - J[1]) @ R.T + J[1])


def test_pca_pose_and_mean_hand(model, layer):
    coeffs = np.array([0.5, -0.3, 0.2, 0.1, 0.0, -0.4])
    v_pca, _, _ = pose(layer, hand_pose=coeffs)
    v_aa, _, _ = pose(layer, hand_pose=coeffs @ model.hands_components[:6])
    assert np.allclose(v_pca, v_aa)
    v_mean, _, _ = pose(layer, flat_hand_mean=False)
    v_explicit, _, _ = pose(layer, hand_pose=model.hands_mean)
    assert np.allclose(v_mean, v_explicit) and not np.allclose(v_mean, pose(layer)[0])


def test_joints_come_in_the_reference_order_with_fingertip_vertices(layer):
    v, joints, _ = pose(layer, hand_pose=np.random.default_rng(0).normal(0, 0.3, 45))
    assert joints.shape == (21, 3)
    for name_index, tip in zip((4, 8, 12, 16, 20), FINGERTIP_VERTICES):
        assert np.allclose(joints[name_index], v[tip])


def test_batch_equals_one_at_a_time(layer):
    rng = np.random.default_rng(1)
    go, hp = rng.normal(size=(4, 3)), rng.normal(0, 0.3, (4, 45))
    b, t = rng.normal(size=(4, 10)), rng.normal(size=(4, 3))
    batch = layer(go, hp, b, t).vertices.numpy()
    for i in range(4):
        assert np.allclose(batch[i], layer(go[i:i + 1], hp[i:i + 1], b[i:i + 1], t[i:i + 1]).vertices[0].numpy())


def test_reframe_gives_the_same_hand_in_the_new_frame(layer):
    rng = np.random.default_rng(2)
    go, hp = rng.normal(size=(1, 3)), rng.normal(0, 0.3, (1, 45))
    b, t = rng.normal(size=(1, 10)), rng.normal(size=(1, 3))
    rot, trans = Rotation.from_rotvec([0.4, 0.2, -0.9]).as_matrix(), np.array([0.5, -0.1, 0.2])
    before = layer(go, hp, b, t).vertices[0].numpy()
    go2, t2 = reframe(layer, go, t, b, rot, trans)
    assert np.allclose(layer(go2, hp, b, t2).vertices[0].numpy(), before @ rot.T + trans, atol=1e-9)


def test_missing_model_names_the_flag_and_the_variable(tmp_path, monkeypatch):
    monkeypatch.delenv("GRASPLINE_MANO_MODEL", raising=False)
    with pytest.raises(MANOModelMissing, match="--mano-model.*GRASPLINE_MANO_MODEL"):
        model_path()
    with pytest.raises(MANOModelMissing, match="does not exist.*--mano-model"):
        model_path(tmp_path / "MANO_RIGHT.pkl")


@pytest.mark.parametrize("field, value, problem", [
    ("v_template", np.zeros((700, 3)), "shape"), ("posedirs", np.full((778, 3, 135), np.nan), "NaN"),
    ("weights", None, "missing")])
def test_malformed_model_names_the_field(tmp_path, field, value, problem):
    path = tmp_path / "MANO_RIGHT.pkl"
    data = fixtures.mano_arrays()
    if value is None:
        del data[field]
    else:
        data[field] = value
    fixtures.dump_pickle(path, data)
    with pytest.raises(ValueError, match=f"{path}.*'{field}'.*{problem}"):
        MANOModel.load(path)
