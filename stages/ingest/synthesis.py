"""ShadowHand grasp synthesis for one object: place, close, then optimise a grasp energy.

For each action a part affords, candidates start from different points of that part (farthest-point
spread). Each is built in three steps:

1. place: the action's anchor (palm centre, fingertips, index tip, finger pads; `ACTION_SHAPES`) at
   the surface point, the palm facing the surface, the fingers in the action's open shape;
2. close: each closing finger moves from its open to its closed shape and stops at first contact
   with the object (GraspIt's auto-grasp, batched over candidates and closing levels);
3. refine: Adam on the energy

    E = w_c E_contact + w_p (E_pen_hand + E_pen_object) + w_q E_prior

   E_contact: for each finger group the action needs, min over its pad points of (distance to the
   target part's points + |object SDF|): the pad nearest the part, on the surface; E_pen_hand: depth of hand surface points inside the object
   (its SDF grid); E_pen_object: depth of object points inside the hand's collision primitives;
   E_prior: squared distance of the joints to the closed shape. Joint limits and the J1/J0 tendon
   coupling hold by construction (`ShadowHand.expand`).

Self-penetration is checked after refinement rather than inside it: it costs more per step than all
other terms together (measured: 14 ms of ~50 ms at B = 48). Optimising from random poses alone ends
in local minima with fingers short of the part (measured on a mug: 0 of 36 candidates had 3 fingers
on the target after 300 steps); closing first gives the optimiser contacts to refine.

Then each grasp is judged on the exact geometry: fingers on the target part, penetration volume
(hoi.metrics), self-penetration, and for holding actions the physics test (hoi.physics).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hoi import metrics
from hoi.shadowhand import ShadowHand
from hoi.shadowhand.rotations import matrix_to_rot6d, rot6d_to_matrix
from schemas.taxonomy import (HANDLE_GRASP, LEVER, LIFT, NULL, PRESS, PULL, SUPPORT, TWIST, WRAP_GRASP)

# Pad-point groups, by the links they lie on.
FINGER_LINKS = {
    "palm": ("palm",),
    "thumb": ("thmiddle", "thdistal"),
    "index": ("ffmiddle", "ffdistal"),
    "middle": ("mfmiddle", "mfdistal"),
    "ring": ("rfmiddle", "rfdistal"),
    "little": ("lfmiddle", "lfdistal"),
    "thumb_tip": ("thdistal",),
    "index_tip": ("ffdistal",),
    "middle_tip": ("mfdistal",),
    "finger_pads": ("ffproximal", "mfproximal", "rfproximal", "ffmiddle", "mfmiddle", "rfmiddle"),
}
# Links of each finger that closing moves (its contact stops it).
CHAINS = {
    "FF": ("ffproximal", "ffmiddle", "ffdistal"), "MF": ("mfproximal", "mfmiddle", "mfdistal"),
    "RF": ("rfproximal", "rfmiddle", "rfdistal"), "LF": ("lfproximal", "lfmiddle", "lfdistal"),
    "TH": ("thproximal", "thmiddle", "thdistal"),
}
FLAT = {}
SPREAD_THUMB = {"THJ4": 0.6, "THJ3": 0.9, "THJ1": 0.3}          # thumb swung in front of the palm
OPPOSED_THUMB = {"THJ4": 1.0, "THJ3": 1.2, "THJ1": -0.5, "THJ0": -1.2}
RESTING_THUMB = {"THJ3": 0.3}


def fingers(mcp: float, pip: float, which=("FF", "MF", "RF", "LF")) -> dict[str, float]:
    """MCP (J2) and PIP (J1) flexion in radians for the named fingers; J0 follows J1 (tendon)."""
    return {f"{f}J{j}": v for f in which for j, v in ((2, mcp), (1, pip))}


@dataclass(frozen=True)
class ActionShape:
    groups: tuple[str, ...]         # pad groups that must touch the target part
    anchor: str                     # the pad group placed at the target point
    standoff_m: float               # anchor distance from the surface when placed
    open: dict = field(default_factory=dict)     # joint angles by name (others 0)
    closed: dict = field(default_factory=dict)   # where closing fingers head
    closing: tuple[str, ...] = ()   # fingers that close until contact
    wrap_axis: bool = False         # fingers curl around the part's long axis


# The hand shape each action needs: power wrap (Handle-grasp, Wrap-grasp), fingertip precision
# (Twist), extended index (Press), flat palm (Support), hook (Pull, Lift), lateral push (Lever).
# Null grasps touch parts that afford nothing with the fingertips.
_POWER = dict(groups=("palm", "thumb", "index", "middle", "ring"), anchor="palm", standoff_m=0.008,
              open={**fingers(0.3, 0.3), **SPREAD_THUMB}, closed={**fingers(1.5, 1.5), **OPPOSED_THUMB},
              closing=("FF", "MF", "RF", "LF", "TH"), wrap_axis=True)
_HOOK = dict(groups=("index", "middle", "ring"), anchor="finger_pads", standoff_m=0.006,
             open={**fingers(0.2, 0.3), **RESTING_THUMB}, closed={**fingers(0.4, 1.55), **RESTING_THUMB},
             closing=("FF", "MF", "RF", "LF"), wrap_axis=True)
_PINCH = dict(groups=("thumb_tip", "index_tip", "middle_tip"), anchor="index_tip", standoff_m=0.0,
              open={**fingers(0.5, 0.5, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **SPREAD_THUMB},
              closed={**fingers(1.2, 1.2, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **OPPOSED_THUMB},
              closing=("FF", "MF", "TH"))
ACTION_SHAPES = {
    HANDLE_GRASP: ActionShape(**_POWER),
    WRAP_GRASP: ActionShape(**_POWER),
    TWIST: ActionShape(**_PINCH),
    PRESS: ActionShape(("index_tip",), "index_tip", 0.002,
                       open={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB},
                       closed={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB}),
    SUPPORT: ActionShape(("palm",), "palm", 0.002, open=dict(RESTING_THUMB), closed=dict(RESTING_THUMB)),
    PULL: ActionShape(**_HOOK),
    LIFT: ActionShape(**_HOOK),
    LEVER: ActionShape(("finger_pads",), "finger_pads", 0.002, open={**fingers(0.1, 0.1), **RESTING_THUMB},
                       closed={**fingers(0.1, 0.1), **RESTING_THUMB}),
    NULL: ActionShape(**{**_PINCH, "groups": ("thumb_tip", "index_tip")}),
}

CONTACT_M = metrics.CONTACT_THRESHOLD_M
CLOSING_LEVELS = 16        # steps from the open to the closed shape
TOUCH_M = 0.002            # a closing finger stops when it comes this close to the surface
TARGET_POINTS = 256        # target-part points per candidate
OBJECT_POINTS = 256        # object points tested against the hand primitives
PENETRATION_POINTS = 512   # hand surface points tested against the object SDF
WEIGHTS = dict(contact=10.0, penetration=200.0, prior=0.02)
LEARNING_RATES = dict(trans=1e-3, rot=5e-3, joints=1e-2)


@dataclass
class Candidates:
    """A batch of B grasps being optimised, with what each is for."""
    trans: torch.Tensor        # (B, 3) palm position
    rot6d: torch.Tensor        # (B, 6) palm rotation
    q_reduced: torch.Tensor    # (B, 20) independent joints
    prior: torch.Tensor        # (B, 24) the action's closed shape (the prior)
    targets: torch.Tensor      # (B, T, 3) target part points
    group_mask: torch.Tensor   # (B, G) which finger groups must touch
    action: np.ndarray         # (B,) class the grasp is for
    part: np.ndarray           # (B,) target part index, or the Null parts' indices
    q_open: torch.Tensor       # (B, 24) the action's open shape


class GraspSynthesizer:
    """Grasps for one object instance (in its object frame)."""

    def __init__(self, hand: ShadowHand, points: np.ndarray, normals: np.ndarray, part_index: np.ndarray,
                 object_sdf, steps: int):
        self.hand = hand
        self.points, self.normals, self.part_index = points, normals, part_index
        self.sdf = object_sdf
        self.steps = steps
        self.link_id = {name: i for i, name in enumerate(hand.link_names)}
        pad = hand.surface.contact
        self.group_names = tuple(FINGER_LINKS)
        self.group_points = [torch.nonzero(pad & torch.isin(hand.surface.link, self._links(ls)))[:, 0]
                             for ls in FINGER_LINKS.values()]
        empty = [g for g, idx in zip(self.group_names, self.group_points) if not len(idx)]
        if empty:
            raise ValueError(f"hand surface sample of {len(hand.surface.link)} points has no pad points on "
                             f"{', '.join(empty)}; use more hand points")
        self.chain_points = {f: torch.nonzero(torch.isin(hand.surface.link, self._links(ls)))[:, 0]
                             for f, ls in CHAINS.items()}
        self.pad_normal = torch.tensor([0.0, -1.0, 0.0])  # the palm faces −y (hoi.shadowhand.surface)
        self.finger_axis = torch.tensor([0.0, 0.0, 1.0])  # fingers point along +z at rest
        every = max(1, len(hand.surface.link) // PENETRATION_POINTS)
        self.pen_link = hand.surface.link[::every]
        self.pen_local = hand.surface.points[::every]

    def _links(self, names) -> torch.Tensor:
        return torch.tensor([self.link_id[n] for n in names])

    def joints(self, by_name: dict[str, float]) -> torch.Tensor:
        """(24,) coupled joint vector from {joint name: angle}, others 0, clamped to the limits."""
        q = torch.zeros(len(self.hand.joint_names))
        for name, value in by_name.items():
            q[self.hand.joint_names.index(name)] = value
        return self.hand.couple(q[None])[0]

    # -- placing --------------------------------------------------------------------------------------

    def candidates(self, requests: list[tuple[int, object, int]], rng: np.random.Generator) -> Candidates:
        """requests: (action, target part index or array of part indices, count) -> placed candidates."""
        rows = []
        for action, part, count in requests:
            idx = np.flatnonzero(np.isin(self.part_index, part))
            for start in idx[_farthest_points(self.points[idx], count, rng)]:
                rows.append(self._place(action, part, start, idx, rng))
        trans, rot, q_open, q_closed, targets, groups, actions, parts = zip(*rows)
        q_open = torch.stack(q_open)
        return Candidates(torch.stack(trans), matrix_to_rot6d(torch.stack(rot)), self.hand.reduce(q_open),
                          torch.stack(q_closed), torch.stack(targets), torch.stack(groups),
                          np.array(actions), np.array(parts, dtype=object), q_open)

    def _place(self, action, part, start, part_idx, rng):
        shape = ACTION_SHAPES[action]
        x, n = self.points[start], self.normals[start]
        axis = _principal_axis(self.points[part_idx])
        if shape.wrap_axis and abs(axis @ n) < 0.9:
            u = np.cross(axis, n)                         # fingers curl around the long axis
        else:
            u = np.cross(n, rng.normal(size=3))
        u = u / np.linalg.norm(u) * rng.choice([-1.0, 1.0])
        u = _rotate(u, n, rng.normal(0, np.radians(15)))  # roll jitter for diversity
        rot = _frame(torch.tensor(-n, dtype=torch.float32), torch.tensor(u, dtype=torch.float32),
                     self.pad_normal, self.finger_axis)
        q_open, q_closed = self.joints(shape.open), self.joints(shape.closed)
        rest = self.hand.forward_kinematics(torch.zeros(1, 3), torch.eye(3)[None], q_open[None])
        anchor_local = self.hand.surface_points(rest)[0, self.group_points[self.group_names.index(shape.anchor)]].mean(0)
        trans = torch.tensor(x + n * shape.standoff_m, dtype=torch.float32) - rot @ anchor_local
        targets = self.points[rng.choice(part_idx, TARGET_POINTS, replace=len(part_idx) < TARGET_POINTS)]
        groups = torch.tensor([g in shape.groups for g in self.group_names])
        return trans, rot, q_open, q_closed, torch.tensor(targets, dtype=torch.float32), groups, action, part

    # -- closing --------------------------------------------------------------------------------------

    def close(self, c: Candidates) -> None:
        """Auto-grasp: each closing finger moves from open towards closed, whole until any of its
        links comes within TOUCH_M of the object, then with its knuckle (MCP) frozen until the
        middle or distal phalanx does. Updates c.q_reduced in place."""
        h = self.hand
        closes = {f: torch.tensor([f in ACTION_SHAPES[a].closing for a in c.action]) for f in CHAINS}
        q = c.q_open.clone()
        for stage in ("whole", "distal"):
            frozen = {f"{f}J2" for f in CHAINS} | {"THJ4", "THJ3"} if stage == "distal" else set()
            moving = torch.tensor([n not in frozen for n in h.joint_names])
            levels = self._first_contact(c, q, moving)
            for finger, level in levels.items():
                joints = torch.tensor([n.startswith(finger) and n not in frozen for n in h.joint_names])
                share = torch.where(closes[finger], level, torch.zeros_like(level))[:, None]   # (B, 1)
                q = torch.where(joints, q + share * (c.prior - q), q)
        c.q_reduced = h.reduce(h.couple(q))

    def _first_contact(self, c: Candidates, q: torch.Tensor, moving: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per finger, the largest share s of the way from q to the closed shape (moving joints only)
        at which the finger is still clear of the object: {finger: (B,) in [0, 1]}."""
        h = self.hand
        B, K = len(q), CLOSING_LEVELS
        s = torch.linspace(0, 1, K)
        path = q[:, None] + s[None, :, None] * ((c.prior - q) * moving)[:, None]          # (B, K, 24)
        with torch.no_grad():
            poses = h.forward_kinematics(c.trans.repeat_interleave(K, 0),
                                         rot6d_to_matrix(c.rot6d).repeat_interleave(K, 0), h.couple(path.reshape(B * K, -1)))
            out = {}
            for finger, idx in self.chain_points.items():
                points = _place(poses, h.surface.link[idx], h.surface.points[idx])  # (B K, P_f, 3)
                blocked = (self.sdf(points).amin(1) < TOUCH_M).view(B, K)
                first = torch.where(blocked.any(1), blocked.float().argmax(1), torch.full((B,), K))
                out[finger] = s[(first - 1).clamp(min=0)]
        return out

    # -- optimisation ---------------------------------------------------------------------------------

    def optimise(self, c: Candidates, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        object_points = torch.tensor(self.points[rng.choice(len(self.points), OBJECT_POINTS, replace=False)],
                                     dtype=torch.float32)
        trans = c.trans.clone().requires_grad_()
        rot6d = c.rot6d.clone().requires_grad_()
        q_red = c.q_reduced.clone().requires_grad_()
        optimiser = torch.optim.Adam([
            {"params": [trans], "lr": LEARNING_RATES["trans"]},
            {"params": [rot6d], "lr": LEARNING_RATES["rot"]},
            {"params": [q_red], "lr": LEARNING_RATES["joints"]}])
        for _ in range(self.steps):
            energy = self.energy(trans, rot6d, q_red, c, object_points)
            optimiser.zero_grad()
            energy["total"].sum().backward()
            optimiser.step()
        with torch.no_grad():
            energy = self.energy(trans, rot6d, q_red, c, object_points)
        return {"trans": trans.detach(), "rot": rot6d_to_matrix(rot6d.detach()),
                "q": self.hand.expand(q_red.detach()), "energy": energy["total"]}

    def energy(self, trans, rot6d, q_red, c: Candidates, object_points) -> dict[str, torch.Tensor]:
        h = self.hand
        q = h.expand(q_red)                                           # (B, 24) within limits, coupled
        poses = h.forward_kinematics(trans, rot6d_to_matrix(rot6d), q)  # (B, L, 4, 4)
        contact = torch.zeros(len(q))
        for g, idx in enumerate(self.group_points):
            if not c.group_mask[:, g].any():
                continue
            pads = _place(poses, h.surface.link[idx], h.surface.points[idx])  # (B, P_g, 3)
            to_part = torch.cdist(pads, c.targets).amin(2)            # (B, P_g) to the part's points
            gap = self.sdf(pads).abs()                                # (B, P_g) to the surface
            contact = contact + c.group_mask[:, g] * (to_part + gap).amin(1)
        surface = _place(poses, self.pen_link, self.pen_local)        # (B, P', 3)
        pen_hand = (-self.sdf(surface)).clamp(min=0).sum(1)           # (B,)
        pen_object = (-h.signed_distance(object_points.expand(len(q), -1, -1), poses, forearm=False)
                      ).clamp(min=0).sum(1)
        prior = ((q - c.prior) ** 2).sum(1)
        total = (WEIGHTS["contact"] * contact + WEIGHTS["penetration"] * (pen_hand + pen_object)
                 + WEIGHTS["prior"] * prior)
        return {"total": total, "contact": contact, "penetration": pen_hand + pen_object}


def _place(poses: torch.Tensor, link: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Points fixed in links: poses (B, L, 4, 4), link (P,), local (P, 3) -> world (B, P, 3)."""
    pose = poses[:, link]
    return (pose[..., :3, :3] @ local[..., None])[..., 0] + pose[..., :3, 3]


def _farthest_points(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of `count` well-spread points (greedy farthest-point sampling from a random start)."""
    chosen = [int(rng.integers(len(points)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(dist.argmax()))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def _principal_axis(points: np.ndarray) -> np.ndarray:
    centred = points - points.mean(0)
    return np.linalg.svd(centred, full_matrices=False)[2][0]


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of v about a unit axis."""
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * (axis @ v) * (1 - np.cos(angle))


def _frame(world_a: torch.Tensor, world_b: torch.Tensor, local_a: torch.Tensor, local_b: torch.Tensor) -> torch.Tensor:
    """The rotation R with R local_a = world_a and R local_b ≈ world_b (a, b orthogonal unit vectors)."""
    def basis(a, b):
        b = b - (a @ b) * a
        b = b / b.norm()
        return torch.stack([a, b, torch.linalg.cross(a, b)], dim=1)

    return basis(world_a, world_b) @ basis(local_a, local_b).T


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str                  # "" when accepted
    contact: bool                # any hand point within 5 mm of (or inside) the object
    penetration_volume_cm3: float
    sim_displacement_cm: float   # NaN when not simulated
    held_6dir: bool


def judge(synth: GraspSynthesizer, grasp: dict, c: Candidates, voxels: np.ndarray, simulator,
          holding: set[int], max_penetration_cm3: float,
          max_displacement_cm: float) -> list[Verdict]:
    """Check each optimised grasp on the exact geometry (and in physics for holding actions)."""
    from scipy.spatial import cKDTree

    from hoi.physics import HandShapes

    h = synth.hand
    with torch.no_grad():
        poses = h.forward_kinematics(grasp["trans"], grasp["rot"], grasp["q"])
        surface = h.surface_points(poses).numpy()
        inside = h.inside(torch.tensor(voxels, dtype=torch.float32).expand(len(surface), -1, -1), poses).numpy()
        self_pen = h.self_penetration(poses).numpy()
        shapes = hand_shapes(h, poses)
    tree = cKDTree(synth.points)
    verdicts = []
    for b in range(len(surface)):
        sdf = synth.sdf.signed_distance(surface[b])
        touching = sdf <= CONTACT_M
        _, nearest = tree.query(surface[b][touching])
        touched_parts = synth.part_index[nearest]
        target = np.atleast_1d(c.part[b])
        groups_on_target = sum(
            bool(np.isin(synth.part_index[tree.query(surface[b][idx][touching[idx]])[1]], target).any())
            for g, idx in enumerate(synth.group_points) if c.group_mask[b, g] and touching[idx].any())
        needed = max(1, int(np.ceil(0.6 * int(c.group_mask[b].sum()))))
        volume = metrics.penetration_volume_cm3(voxels, inside[b])
        contact = bool(touching.any())
        displacement, held, reason = float("nan"), False, ""
        if c.action[b] == NULL and not np.isin(touched_parts, target).all():
            reason = "touches a part with an affordance"
        elif groups_on_target < needed:
            reason = "too few fingers on the target part"
        elif volume > max_penetration_cm3:
            reason = "penetration"
        elif self_pen[b] > 1e-3:
            reason = "self-penetration"
        elif c.action[b] in holding:
            result = simulator.test(shapes[b])
            displacement, held = float(result.displacement_cm[0]), result.held(max_displacement_cm)
            if not held:
                reason = "not held in all 6 gravity directions"
        verdicts.append(Verdict(reason == "", reason, contact, volume, displacement, held))
    return verdicts


def hand_shapes(hand: ShadowHand, poses: torch.Tensor) -> list:
    """The hand's capsules and boxes (the forearm hull left out) placed by `poses`, per grasp."""
    from hoi.physics import HandShapes
    from hoi.shadowhand import collision

    prims = hand.primitives
    keep = [i for i, kind in enumerate(prims.kinds) if kind != "mesh"]
    rot, pos = collision.primitive_poses(prims, poses)
    kind = np.array([prims.kinds[i] for i in keep])
    size = prims.size[keep].numpy()
    return [HandShapes(kind, size, rot[b, keep].numpy(), pos[b, keep].numpy()) for b in range(len(poses))]
