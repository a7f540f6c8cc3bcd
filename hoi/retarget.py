"""Retargeting a human grasp (MANO's 21 keypoints, metres, object frame) to ShadowHand joints and root pose.

    hand = ShadowHand.load(n_surface_points=64)
    out = retarget(mano_joints, hand, object_points=surface_sample)   # Retargeted: trans, rot, q, errors

dex-retargeting's position formulation, batched and in torch: Adam on the root translation, a 6-D root
rotation and the 20 independent joints (`ShadowHand.expand` derives the 4 tendon-coupled J0s), each
joint projected back inside its limits after every step. The loss per hand:

- Huber (δ 2 cm, dex-retargeting's `huber_delta`) on the distance of each of the 21 keypoints to its
  target; fingertips count double, the wrist half (see `RetargetConfig`);
- palm-to-tip and palm-to-middle-joint directions (1 − cos), the 10 vectors of dex-retargeting's
  vector mode, so a finger that cannot reach still points where the human finger does;
- a small pull towards the rest pose (all joints 0, the flat hand), which decides the joints the
  keypoints do not: the two wrist joints (the palm is the root) and redundant abductions;
- with object points, their summed depth inside the hand's collision geometry (DexGraspNet's E_pen).

Scale: positions are matched as they are, not scaled. The keypoints live in the object's frame and a
grasp is its contacts: scaling the human hand by dex-retargeting's 1.2 about the wrist would move a
fingertip 18 cm from the wrist 3.6 cm off the surface it touches. The ShadowHand is larger than the
human hand (palm origin to middle tip 19.5 cm); the mismatch goes where it matters least, to the
half-weighted wrist (the palm sits back) and to fingers curled a little more. Measured on the
ShadowHand shrunk by 1.2 about its wrist, at random joints: tips 0.40 cm, wrist 1.8 cm, all 21
keypoints 0.65 cm off on average. The direction terms are scale-free, so they need no scale either.
Errors are therefore reported against the targets as given.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from hoi.shadowhand import KEYPOINT_NAMES, ShadowHand, matrix_to_rot6d, rot6d_to_matrix
from schemas.errors import DatasetError

N_KEYPOINTS = len(KEYPOINT_NAMES)
TIPS = tuple(i for i, n in enumerate(KEYPOINT_NAMES) if n.endswith("_tip"))
# dex-retargeting's "middle" links: the thumb's hub (MANO joint 2) and each finger's J1 joint (pip)
MIDDLES = tuple(KEYPOINT_NAMES.index(n) for n in ("thumb_mcp", "index_pip", "middle_pip", "ring_pip", "little_pip"))
# wrist + the five finger bases: fixed in the palm frame (all but the little finger's, on LFJ4)
ROOT_FIT = tuple(KEYPOINT_NAMES.index(n) for n in
                 ("wrist", "thumb_cmc", "index_mcp", "middle_mcp", "ring_mcp", "little_mcp"))
WRIST = KEYPOINT_NAMES.index("wrist")
STEPS = 200


@dataclass(frozen=True)
class RetargetConfig:
    huber_delta_m: float = 0.02
    """Huber threshold on a keypoint's distance: quadratic below, linear above (dex-retargeting: 0.02)."""
    tip_weight: float = 2.0
    """Weight of each fingertip's position term; other joints 1, the wrist `wrist_weight`."""
    wrist_weight: float = 0.5
    """Weight of the wrist: the ShadowHand's larger palm cannot put wrist and tips both in place."""
    direction_weight: float = 0.05
    """Weight of the mean 1 − cos between robot and human palm-to-tip / palm-to-middle vectors. On the
    1.2-times-smaller hand, 0.05 brings the directions from 4.0 to 2.9 degrees off and the joints
    closer to the true ones (0.124 to 0.114 rad mean) for 0.1 mm more tip error; 0.2 costs 0.4 mm."""
    rest_weight: float = 1e-5
    """Weight of the mean squared distance (rad²) of the 20 joints to the rest pose (all zero): a tie
    breaker: every joint 1 rad from rest weighs as much as a 0.6 mm error on every keypoint."""
    penetration_weight: float = 0.1
    """Weight (1/m) of the summed depth of object points inside the hand's collision geometry. The sum
    grows with the sample's density: set on 1,100 points filling a hand-sized box, where it takes a flat
    hand from 8.9 mm deep (158 points inside) to 0.6 mm (3 inside) for 0.75 cm keypoint error."""
    lr_joints: float = 0.2
    """Adam step for the joints (rad); all steps decay to 0 along a cosine over the run. At 0.05, 300
    steps still fall short of what 0.2 reaches in 200; 0.3 (the other steps doubled) left a hand stuck."""
    lr_trans: float = 0.01
    """Adam step for the root translation (m)."""
    lr_rot: float = 0.05
    """Adam step for the 6-D root rotation."""

    def __post_init__(self):
        for name in ("huber_delta_m", "lr_joints", "lr_trans", "lr_rot"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RetargetConfig.{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Retargeted:
    trans: torch.Tensor              # (B, 3) palm (root) position
    rot: torch.Tensor                # (B, 3, 3)
    q: torch.Tensor                  # (B, 24) coupled, within limits
    keypoint_error_cm: torch.Tensor  # (B,) mean distance of the 21 keypoints to the targets
    tip_error_cm: torch.Tensor       # (B,) mean over the 5 fingertips


def retarget(keypoints: torch.Tensor, hand: ShadowHand, object_points: torch.Tensor | None = None,
             steps: int = STEPS, config: RetargetConfig = RetargetConfig()) -> Retargeted:
    """Human keypoints (B, 21, 3) in `KEYPOINT_NAMES` order (MANO's `JOINT_ORDER`), metres -> the
    ShadowHand pose that best matches them; object points (B, N, 3) add the penetration term.
    Deterministic: a fixed number of steps from a closed-form start (`fit_root`). 200 steps: the round
    trip of the ShadowHand's own keypoints is then at 0.02 mm mean tip error, a human-sized hand within
    0.3% of its 300-step loss. Wrong shapes raise ValueError; NaN or infinite rows `DatasetError`."""
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    target = _checked(keypoints, "keypoints", (N_KEYPOINTS, 3), hand.lower)
    points = None if object_points is None else _checked(object_points, "object_points", (None, 3), hand.lower)
    if points is not None and len(points) != len(target):
        raise ValueError(f"object_points holds {len(points)} hands, keypoints {len(target)}")
    trans, rot = fit_root(hand, target)
    q_lo, q_hi = reduced_limits(hand)
    params = [trans.clone().requires_grad_(), matrix_to_rot6d(rot).requires_grad_(),
              target.new_zeros(len(target), len(q_lo)).clamp(q_lo, q_hi).requires_grad_()]
    optimiser = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in
                                  zip(params, (config.lr_trans, config.lr_rot, config.lr_joints))])
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, max(steps, 1), eta_min=0.0)
    for _ in range(steps):
        optimiser.zero_grad()
        # hands are independent: summing keeps each hand's gradient its own, and Adam is per element
        loss(hand, *params, target, points, config).sum().backward()
        optimiser.step()
        schedule.step()
        with torch.no_grad():
            params[2].copy_(torch.minimum(torch.maximum(params[2], q_lo), q_hi))
    return _result(hand, *(p.detach() for p in params), target)


def loss(hand: ShadowHand, trans: torch.Tensor, rot6d: torch.Tensor, q_reduced: torch.Tensor, target: torch.Tensor,
         points: torch.Tensor | None, config: RetargetConfig) -> torch.Tensor:
    """(B,) retargeting loss of the hands (B, 3), (B, 6), (B, 20) against targets (B, 21, 3)."""
    poses = hand.forward_kinematics(trans, rot6d_to_matrix(rot6d), hand.expand(q_reduced))  # (B, L, 4, 4)
    robot = hand.keypoints(poses)                                                           # (B, 21, 3)
    weight = keypoint_weights(config, target)                                               # (21,)
    position = (huber(robot - target, config.huber_delta_m) * weight).sum(-1) / weight.sum()
    total = position + config.direction_weight * direction_loss(robot, target) \
        + config.rest_weight * q_reduced.square().mean(-1)
    if points is not None:
        depth = (-hand.signed_distance(points, poses, forearm=False)).clamp(min=0)          # (B, N)
        total = total + config.penetration_weight * depth.sum(-1)
    return total


def huber(diff: torch.Tensor, delta: float) -> torch.Tensor:
    """(..., 3) -> (...): Huber of the Euclidean length, 0.5 d²/δ below δ, d − δ/2 above (C¹ at δ)."""
    d2 = diff.square().sum(-1)
    d = d2.clamp(min=1e-12).sqrt()  # sqrt's gradient is infinite at 0: the quadratic branch is used there
    return torch.where(d < delta, 0.5 * d2 / delta, d - 0.5 * delta)


def direction_loss(robot: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 21, 3) twice -> (B,) mean 1 − cos over the palm-to-tip and palm-to-middle vectors."""
    ends = list(TIPS + MIDDLES)
    robot_vec = robot[:, ends] - robot[:, WRIST:WRIST + 1]     # (B, 10, 3)
    target_vec = target[:, ends] - target[:, WRIST:WRIST + 1]  # (B, 10, 3)
    return (1 - torch.nn.functional.cosine_similarity(robot_vec, target_vec, dim=-1, eps=1e-9)).mean(-1)


def keypoint_weights(config: RetargetConfig, like: torch.Tensor) -> torch.Tensor:
    weight = torch.ones(N_KEYPOINTS, dtype=like.dtype, device=like.device)
    weight[list(TIPS)] = config.tip_weight
    weight[WRIST] = config.wrist_weight
    return weight


def reduced_limits(hand: ShadowHand) -> tuple[torch.Tensor, torch.Tensor]:
    """(20,) lower and upper bounds of the independent joints, the J1s narrowed to where their
    coupled J0 stays inside its limits (`couple` clamps there, and its gradient vanishes beyond)."""
    return hand.reduce(hand.couple(hand.lower[None]))[0], hand.reduce(hand.couple(hand.upper[None]))[0]


def fit_root(hand: ShadowHand, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Kabsch fit of the rest-pose ShadowHand's wrist and finger bases to the targets' (B, 21, 3) ->
    palm translation (B, 3) and rotation (B, 3, 3); rotation and translation only, no scale."""
    zero = target.new_zeros(1, len(hand.joint_names))
    eye = torch.eye(3, dtype=target.dtype, device=target.device)[None]
    model = hand.keypoints(hand.forward_kinematics(zero[:, :3], eye, zero))[0, list(ROOT_FIT)]  # (6, 3), palm frame
    ours = target[:, list(ROOT_FIT)]                                                             # (B, 6, 3)
    model_centre, ours_centre = model.mean(0), ours.mean(1)
    cov = (ours - ours_centre[:, None]).transpose(1, 2) @ (model - model_centre)                 # (B, 3, 3)
    u, _, vt = torch.linalg.svd(cov)
    flip = target.new_ones(len(target), 3)
    flip[:, 2] = torch.sign(torch.linalg.det(u @ vt))  # a reflection would mirror the hand: turn it into a rotation
    rot = u @ torch.diag_embed(flip) @ vt
    return ours_centre - (rot @ model_centre[:, None])[..., 0], rot


def _result(hand: ShadowHand, trans: torch.Tensor, rot6d: torch.Tensor, q_reduced: torch.Tensor,
            target: torch.Tensor) -> Retargeted:
    rot, q = rot6d_to_matrix(rot6d), hand.expand(q_reduced)
    error = (hand.keypoints(hand.forward_kinematics(trans, rot, q)) - target).norm(dim=-1) * 100  # (B, 21) cm
    return Retargeted(trans, rot, q, error.mean(-1), error[:, list(TIPS)].mean(-1))


def _checked(values, name: str, row_shape: tuple[int | None, ...], like: torch.Tensor) -> torch.Tensor:
    """(B, *row_shape) finite tensor of `like`'s dtype and device; a ValueError quoting the shape or the bad rows."""
    values = torch.as_tensor(values).to(like.device, like.dtype)
    if values.ndim != 1 + len(row_shape) or any(n is not None and n != m for n, m in zip(row_shape, values.shape[1:])):
        want = ", ".join("N" if n is None else str(n) for n in row_shape)
        raise ValueError(f"{name} must be (B, {want}), got {tuple(values.shape)}")
    bad = (~torch.isfinite(values)).flatten(1).any(1).nonzero()[:, 0].tolist()
    if bad:
        shown = ", ".join(map(str, bad[:5])) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        raise DatasetError(f"{name}: row {shown} holds NaN or infinite values")
    return values
