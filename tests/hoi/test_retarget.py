import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoi.mano import MANOLayer, MANOModel
from hoi.retarget import ROOT_FIT, TIPS, RetargetConfig, fit_root, retarget
from hoi.shadowhand import ShadowHand
from hoi.shadowhand import hand as hand_module
from tests.importers import fixtures


@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRASPLINE_CACHE", str(tmp_path_factory.mktemp("cache")))
        hand_module._load.cache_clear()
        yield ShadowHand.load(n_surface_points=64)
    hand_module._load.cache_clear()


@pytest.fixture(scope="module")
def mano_layer(tmp_path_factory):
    return MANOLayer(MANOModel.load(fixtures.write_mano(tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl", seed=0)))


def shadow_keypoints(hand, q, seed):
    """Keypoints (B, 21, 3) of the ShadowHand at joints q (B, 24), palms at random poses within 30 cm."""
    rot = torch.tensor(Rotation.random(len(q), random_state=seed).as_matrix(), dtype=torch.float32)
    trans = torch.tensor(np.random.default_rng(seed).uniform(-0.3, 0.3, (len(q), 3)), dtype=torch.float32)
    return hand.keypoints(hand.forward_kinematics(trans, rot, q))


def keypoint_errors(hand, out, target):
    """(B, 21) distance in cm of the retargeted hand's keypoints to the targets."""
    return (hand.keypoints(hand.forward_kinematics(out.trans, out.rot, out.q)) - target).norm(dim=-1) * 100


def mano_grasps(layer):
    """A flat and two curled poses of the fake MANO hand, turned and moved into an object frame."""
    flat = torch.zeros(45)
    curled = torch.stack([torch.tensor([0.0, 0.0, 0.8]).repeat(15), torch.tensor([0.6, 0.0, 0.0]).repeat(15)])
    pose = torch.cat([flat[None], curled])
    orient, transl = torch.tensor([[0.3, -0.2, 0.1]]).expand(3, 3), torch.tensor([[0.1, 0.0, -0.05]]).expand(3, 3)
    return layer(orient, pose, transl=transl).joints


def assert_valid_joints(hand, q):
    assert torch.isfinite(q).all()
    assert (q >= hand.lower - 1e-6).all() and (q <= hand.upper + 1e-6).all()
    tendon = hand.tendon_lengths(q)
    assert (tendon >= hand.coupling_range[:, 0] - 1e-6).all() and (tendon <= hand.coupling_range[:, 1] + 1e-6).all()
    torch.testing.assert_close(hand.couple(q), q)


def test_round_trip_puts_every_fingertip_within_5mm(hand):
    target = shadow_keypoints(hand, hand.sample_joints(32, torch.Generator().manual_seed(0)), seed=0)
    out = retarget(target, hand)
    error = keypoint_errors(hand, out, target)
    print(f"round trip: tip mean {out.tip_error_cm.mean():.4f} cm, max {error[:, list(TIPS)].max():.4f} cm; "
          f"keypoint mean {out.keypoint_error_cm.mean():.4f} cm, max {error.max():.4f} cm")
    assert error[:, list(TIPS)].max() < 0.5
    assert out.keypoint_error_cm.mean() < 0.1  # measured 0.003
    torch.testing.assert_close(out.tip_error_cm, error[:, list(TIPS)].mean(1))
    torch.testing.assert_close(out.keypoint_error_cm, error.mean(1))


def test_output_obeys_joint_limits_and_tendon_coupling(hand):
    q = hand.sample_joints(16, torch.Generator().manual_seed(1))
    q[:8] = hand.couple(hand.upper.expand(8, -1))  # every joint at its upper limit: the projection must hold
    out = retarget(shadow_keypoints(hand, q, seed=1), hand, steps=60)
    assert_valid_joints(hand, out.q)
    torch.testing.assert_close(out.rot @ out.rot.transpose(1, 2), torch.eye(3).expand(16, 3, 3), atol=1e-5, rtol=0)


def test_root_start_is_exact_when_the_finger_bases_are_at_rest(hand):
    """Wrist and finger bases are fixed in the palm but for the little finger's (on LFJ4): with LFJ4 at 0
    the Kabsch start is the true palm pose, whatever the fingers do."""
    q = hand.sample_joints(8, torch.Generator().manual_seed(2))
    q[:, hand.joint_names.index("LFJ4")] = 0
    target = shadow_keypoints(hand, q, seed=2)
    trans, rot = fit_root(hand, target)
    start = hand.keypoints(hand.forward_kinematics(trans, rot, torch.zeros(8, 24)))
    assert (start[:, list(ROOT_FIT)] - target[:, list(ROOT_FIT)]).norm(dim=-1).max() < 1e-5


def test_human_sized_hand_is_matched_unscaled_within_a_centimetre(hand):
    """The ShadowHand shrunk by dex-retargeting's 1.2 about its wrist stands for a human hand: matched as
    is, its tips come within 0.41 cm on average (measured), the cost of the size mismatch."""
    target = shadow_keypoints(hand, hand.sample_joints(16, torch.Generator().manual_seed(3)), seed=3)
    human = target[:, :1] + (target - target[:, :1]) / 1.2
    out = retarget(human, hand)
    assert out.tip_error_cm.mean() < 0.6 and out.keypoint_error_cm.mean() < 1.0
    assert_valid_joints(hand, out.q)


def test_mano_shaped_hand_gives_finite_valid_joints_and_a_bounded_error(hand, mano_layer):
    """The fake MANO model is a 10 cm blob, not a hand: its 21 keypoints lie within 5.7 cm of their centroid
    and its bones are 0.6-8 cm long, against 2.5-10 cm on the 19.5 cm ShadowHand. The six palm-fixed
    keypoints alone cannot come closer than their rigid-fit residual, 4.6 cm mean here, so the
    measured 3.8-4.0 cm over the 21 keypoints is what retargeting can reach; 4.5 cm fails a start
    left unimproved (7.7-8.4 cm)."""
    target = mano_grasps(mano_layer)
    out = retarget(target, hand)
    trans, rot = fit_root(hand, target)
    start = (hand.keypoints(hand.forward_kinematics(trans, rot, torch.zeros(3, 24))) - target).norm(dim=-1).mean(1)
    print(f"MANO-shaped: keypoint {out.keypoint_error_cm.tolist()} cm, tips {out.tip_error_cm.tolist()} cm, "
          f"start {(start * 100).tolist()} cm")
    assert_valid_joints(hand, out.q)
    assert torch.isfinite(out.trans).all() and torch.isfinite(out.rot).all()
    assert (out.keypoint_error_cm < 4.5).all()
    assert (out.keypoint_error_cm < 0.6 * start * 100).all()


def test_penetration_term_lifts_the_hand_out_of_an_object(hand):
    """Flat-hand targets with a box of points 4 mm to 4 cm under the palm side of the fingers: matched
    alone, the hand sinks 8.9 mm into it."""
    zero = torch.zeros(1, 24)
    target = hand.keypoints(hand.forward_kinematics(zero[:, :3], torch.eye(3)[None], zero))
    axes = torch.linspace(-0.045, 0.045, 10), torch.linspace(-0.04, -0.004, 5), torch.linspace(0.02, 0.2, 22)
    box = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(1, -1, 3)  # (1, 1100, 3)

    def depth_sum(out):
        poses = hand.forward_kinematics(out.trans, out.rot, out.q)
        return (-hand.signed_distance(box, poses, forearm=False)).clamp(min=0).sum().item()

    free, avoiding = retarget(target, hand), retarget(target, hand, object_points=box)
    print(f"penetration: summed depth {depth_sum(free):.4f} m -> {depth_sum(avoiding):.4f} m, "
          f"keypoint error {avoiding.keypoint_error_cm.item():.2f} cm")
    assert depth_sum(avoiding) < 0.1 * depth_sum(free)
    assert avoiding.keypoint_error_cm.item() < 2.0
    assert_valid_joints(hand, avoiding.q)


def test_same_input_gives_identical_output(hand):
    target = shadow_keypoints(hand, hand.sample_joints(2, torch.Generator().manual_seed(4)), seed=4)
    first, second = retarget(target, hand, steps=20), retarget(target.clone(), hand, steps=20)
    for name in ("trans", "rot", "q", "keypoint_error_cm"):
        assert torch.equal(getattr(first, name), getattr(second, name))


def test_nan_keypoints_are_refused_naming_the_row(hand):
    target = torch.zeros(5, 21, 3)
    target[3, 7, 1] = float("nan")
    with pytest.raises(ValueError, match="keypoints: row 3 holds NaN"):
        retarget(target, hand)
    target[3, 7, 1], target[1, 0, 0] = 0.0, float("inf")
    with pytest.raises(ValueError, match="row 1 "):
        retarget(target, hand)


def test_wrong_shapes_are_refused(hand):
    with pytest.raises(ValueError, match=r"keypoints must be \(B, 21, 3\), got \(4, 16, 3\)"):
        retarget(torch.zeros(4, 16, 3), hand)
    with pytest.raises(ValueError, match="object_points holds 3 hands, keypoints 2"):
        retarget(torch.zeros(2, 21, 3), hand, object_points=torch.zeros(3, 10, 3))
    points = torch.zeros(2, 10, 3)
    points[1, 4] = float("nan")
    with pytest.raises(ValueError, match="object_points: row 1 holds NaN"):
        retarget(torch.zeros(2, 21, 3), hand, object_points=points)
    with pytest.raises(ValueError, match="steps must be >= 0, got -1"):
        retarget(torch.zeros(2, 21, 3), hand, steps=-1)
    with pytest.raises(ValueError, match="lr_joints"):
        RetargetConfig(lr_joints=0.0)
