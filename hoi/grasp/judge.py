"""Judging grasps: on the exact geometry (fingers on the target part, penetration volume,
self-penetration) and in physics (hoi.physics): holding actions against gravity from 6 directions,
hooks carrying the object hanging from the fingers (schemas.taxonomy says which actions are which)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hoi import metrics
from hoi.grasp.scene import GraspScene
from hoi.physics import GraspSimulator, HandShapes
from hoi.shadowhand import ShadowHand, collision
from schemas.taxonomy import HOLDING_ACTIONS, HOOK_ACTIONS, NULL

CONTACT_M = metrics.CONTACT_THRESHOLD_M
SELF_PENETRATION_M = 1e-3  # a grasp whose self-penetration energy exceeds this is rejected
HOOK_MAX_DISPLACEMENT_CM = 50.0  # a hanging object swings its centre of mass under the hook by up to
                                # its own size (a bag: 10–30 cm, measured); a dropped one falls ~490 cm in 1 s
ON_TARGET_SHARE = 0.6      # share of the needed finger groups that must touch the target part


@dataclass(frozen=True)
class GraspIntent:
    """What each of a batch of B grasps is for."""
    action: np.ndarray         # (B,) affordance class
    part: np.ndarray           # (B,) object: target part index, or an index array (Null: the parts that afford nothing)
    group_mask: torch.Tensor   # (B, G) finger groups (GraspScene.group_names) that must touch the target
    approach: torch.Tensor     # (B, 3) outward surface normal where the grasp started; a hook is pulled along −approach


@dataclass(frozen=True)
class Limits:
    max_penetration_cm3: float   # accept a grasp only if its penetration volume is below this
    max_displacement_cm: float   # accept a holding grasp only if the object moves less than this


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str                  # "" when accepted
    contact: bool                # any hand point within 5 mm of (or inside) the object
    penetration_volume_cm3: float
    sim_displacement_cm: float   # NaN when not simulated
    held_6dir: bool


@dataclass(frozen=True)
class Geometry:
    reason: str                  # "" when the grasp passes the geometric checks
    contact: bool
    penetration_volume_cm3: float


def judge(scene: GraspScene, iterates: list[dict], intent: GraspIntent, voxels: np.ndarray,
          simulator: GraspSimulator, limits: Limits) -> tuple[dict, list[Verdict]]:
    """Check each grasp on the exact geometry (`geometry`), then in physics: holding actions against
    gravity from 6 directions, hooks with gravity pulling the object off the fingers (−approach).
    iterates: a refinement's snapshots, last first (hoi.grasp.energy.refine). A grasp is judged at the
    latest iterate that passes the geometry (pushing out of the object can cost a hook its contact:
    measured on faucet levers, 18 of 72 hooks passed after 5 steps, none after 25), at the last when
    none does. voxels: (V, 3) centres of the object's interior voxels (hoi.metrics.voxel_centres).
    Returns the judged grasps (one iterate's row each) and their verdicts."""
    judged, checks = _latest_passing(scene, iterates, intent, voxels, limits.max_penetration_cm3)
    with torch.no_grad():
        shapes = hand_shapes(scene.hand, scene.hand.forward_kinematics(judged["trans"], judged["rot"], judged["q"]))
    return judged, [_physics(simulator, shapes[b], intent, b, checks[b], limits.max_displacement_cm)
                    for b in range(len(checks))]


def _latest_passing(scene: GraspScene, iterates: list[dict], intent: GraspIntent, voxels: np.ndarray,
                    max_penetration_cm3: float) -> tuple[dict, list[Geometry]]:
    """Per grasp, the latest iterate that passes the geometry (the last where none does), and its checks."""
    count = len(intent.action)
    chosen = np.zeros(count, dtype=int)              # which iterate each grasp is judged at
    checks = geometry(scene, iterates[0], intent, np.arange(count), voxels, max_penetration_cm3)
    for k, grasp in enumerate(iterates[1:], start=1):
        failed = np.array([b for b in range(count) if checks[b].reason])
        if not len(failed):
            break
        for b, check in zip(failed, geometry(scene, grasp, intent, failed, voxels, max_penetration_cm3)):
            if not check.reason:
                chosen[b], checks[b] = k, check
    judged = {key: torch.stack([iterates[chosen[b]][key][b] for b in range(count)]) for key in iterates[0]}
    return judged, checks


def _physics(simulator: GraspSimulator, shapes: HandShapes, intent: GraspIntent, b: int, check: Geometry,
             max_displacement_cm: float) -> Verdict:
    """The verdict on grasp b: its geometry's, then for holding actions and hooks the simulator's."""
    displacement, held, reason = float("nan"), False, check.reason
    if not reason and intent.action[b] in HOLDING_ACTIONS:
        result = simulator.test(shapes, give_up_cm=max_displacement_cm)
        displacement, held = float(result.displacement_cm[0]), result.held(max_displacement_cm)
        if not held:
            reason = "not held in all 6 gravity directions"
    elif not reason and intent.action[b] in HOOK_ACTIONS:
        pull = -intent.approach[b].numpy()[None].astype(float)
        result = simulator.test(shapes, directions=pull, give_up_cm=HOOK_MAX_DISPLACEMENT_CM)
        displacement = float(result.displacement_cm[0])
        if not (result.contact_kept.all() and displacement < HOOK_MAX_DISPLACEMENT_CM):
            reason = "not carried hanging from the hook"
    return Verdict(reason == "", reason, check.contact, check.penetration_volume_cm3, displacement, held)


def geometry(scene: GraspScene, grasp: dict, intent: GraspIntent, rows: np.ndarray, voxels: np.ndarray,
             max_penetration_cm3: float) -> list[Geometry]:
    """The geometric checks of the grasps in `rows`, cheapest first (a grasp's penetration volume is
    measured only once its contacts pass, its self-penetration only once that passes): Null grasps
    touch only Null parts, enough finger groups on the target part, penetration volume, self-penetration."""
    hand = scene.hand
    with torch.no_grad():
        poses = hand.forward_kinematics(grasp["trans"][rows], grasp["rot"][rows], grasp["q"][rows])
        surface = hand.surface_points(poses)
        # The grid SDF is within √3·pitch of the exact one near the surface (a 1-Lipschitz function,
        # interpolated between exact nodes), so only points it puts that close need the exact query.
        near = (scene.sdf(surface) <= CONTACT_M + np.sqrt(3) * scene.sdf.pitch).numpy()
        surface = surface.numpy()
    reasons, contact = _contact_reasons(scene, intent, rows, surface, near)
    volume = np.full(len(rows), np.nan)
    passing = np.flatnonzero([not r for r in reasons])
    if len(passing):
        with torch.no_grad():
            inside = hand.inside(torch.tensor(voxels, dtype=torch.float32).expand(len(passing), -1, -1),
                                 poses[passing]).numpy()
        for j, i in enumerate(passing):
            volume[i] = metrics.penetration_volume_cm3(voxels, inside[j])
            if volume[i] > max_penetration_cm3:
                reasons[i] = "penetration"
    passing = np.flatnonzero([not r for r in reasons])
    if len(passing):
        with torch.no_grad():
            self_penetration = hand.self_penetration(poses[passing]).numpy()
        for j, i in enumerate(passing):
            if self_penetration[j] > SELF_PENETRATION_M:
                reasons[i] = "self-penetration"
    return [Geometry(r, t, float(v)) for r, t, v in zip(reasons, contact, volume)]


def _contact_reasons(scene: GraspScene, intent: GraspIntent, rows: np.ndarray, surface: np.ndarray,
                     near: np.ndarray) -> tuple[list[str], list[bool]]:
    """Per grasp in `rows` (hand surface points (R, P, 3), those the grid SDF puts near (R, P)): why its
    contacts fail ("" if they pass), and whether it touches the object at all."""
    from scipy.spatial import cKDTree

    tree = cKDTree(scene.points)
    reasons, contact = [], []
    for i, b in enumerate(rows):
        touching = np.zeros(len(surface[i]), dtype=bool)
        touching[near[i]] = scene.sdf.signed_distance(surface[i][near[i]]) <= CONTACT_M
        touched_parts = scene.part_index[tree.query(surface[i][touching])[1]]
        target = np.atleast_1d(intent.part[b])
        groups_on_target = sum(
            bool(np.isin(scene.part_index[tree.query(surface[i][idx][touching[idx]])[1]], target).any())
            for g, idx in enumerate(scene.group_points) if intent.group_mask[b, g] and touching[idx].any())
        needed = max(1, int(np.ceil(ON_TARGET_SHARE * int(intent.group_mask[b].sum()))))
        if intent.action[b] == NULL and not np.isin(touched_parts, target).all():
            reasons.append("touches a part with an affordance")
        elif groups_on_target < needed:
            reasons.append("too few fingers on the target part")
        else:
            reasons.append("")
        contact.append(bool(touching.any()))
    return reasons, contact


def hand_shapes(hand: ShadowHand, poses: torch.Tensor) -> list[HandShapes]:
    """The hand's capsules and boxes (the forearm hull left out) placed by `poses`, per grasp."""
    primitives = hand.primitives
    keep = primitives.solid_index
    rot, pos = collision.primitive_poses(primitives, poses)
    kind = np.array([primitives.kinds[i] for i in keep])
    size = primitives.size[keep].numpy()
    return [HandShapes(kind, size, rot[b, keep].numpy(), pos[b, keep].numpy()) for b in range(len(poses))]
