"""ShadowHand grasp synthesis for one object: place, close, then optimise a grasp energy.

For each action a part affords, candidates start from different points of that part (farthest-point
spread). Each is built in three steps:

1. place: the action's anchor (palm centre, fingertips, index tip, finger pads; `ACTION_SHAPES`) at
   the surface point, the palm facing the surface, the fingers in the action's open shape;
2. close: each closing finger moves from its open to its closed shape and stops at first contact
   with the object (GraspIt's auto-grasp, batched over candidates and closing levels);
3. refine: Adam on the energy

    E = w_c E_contact + w_p (E_pen_hand + E_pen_object + E_pen_self) + w_q E_prior

   E_contact: for each finger group the action needs, min over its pad points of (distance to the
   target part's points + |object SDF|): the pad nearest the part, on the surface; E_pen_hand: depth
   of hand surface points inside the object (its SDF grid); E_pen_object: depth of object points
   inside the hand's collision primitives; E_pen_self: the hand's self-penetration
   (hoi.shadowhand.self_collision);
   E_prior: squared distance of the joints to the closed shape. Joint limits and the J1/J0 tendon
   coupling hold by construction (`ShadowHand.expand`).

Placing fits the open hand first: it rolls about the approach axis and backs off (`_fit`) until its
collision geometry clears the object. The thumb is not closed along a path but chosen from a grid of
its postures (`_place_thumb`): the touching posture that opposes the fingers most. Refinement uses
small steps (it refines contacts; measured: larger Adam steps pushed index tips 1–2 cm off the
part) and includes self-penetration (without it, 3 of 6 mug wraps ended with the thumb through the
index). Optimising from random poses alone ends in local minima with fingers short of the part
(measured on a mug: 0 of 36 candidates had 3 fingers on the target after 300 steps).

Then each grasp is judged on the exact geometry: fingers on the target part, penetration volume
(hoi.metrics), self-penetration — at the latest of its optimisation iterates (one every SNAPSHOT_EVERY
steps) that passes them —, and in physics (hoi.physics): holding actions against gravity from 6
directions, hooks hanging from the fingers (schemas.taxonomy says which actions are which).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hoi import metrics
from hoi.shadowhand import ShadowHand, collision
from hoi.shadowhand.rotations import matrix_to_rot6d, rot6d_to_matrix
from schemas.taxonomy import (
    HANDLE_GRASP,
    HOLDING_ACTIONS,
    HOOK_ACTIONS,
    LEVER,
    LIFT,
    NULL,
    PRESS,
    PULL,
    SUPPORT,
    TWIST,
    WRAP_GRASP,
)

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
ABDUCTED_THUMB = {"THJ4": 1.0, "THJ3": 0.0}                     # out to the side, in the palm's plane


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
    normal_z: tuple[float, float] = (-1.0, 1.0)  # allowed z of the start point's surface normal


# The hand shape each action needs: power wrap (Handle-grasp, Wrap-grasp), fingertip precision
# (Twist), extended index (Press), flat palm (Support), hook (Pull, Lift), lateral push (Lever).
# Null grasps touch parts that afford nothing with the fingertips.
_POWER = dict(groups=("palm", "thumb", "index", "middle", "ring"), anchor="palm", standoff_m=0.003,
              open={**fingers(0.2, 0.2), **ABDUCTED_THUMB}, closed={**fingers(1.5, 1.5), **OPPOSED_THUMB},
              closing=("FF", "MF", "RF", "LF"), wrap_axis=True)
_HOOK = dict(groups=("index", "middle", "ring"), anchor="finger_pads", standoff_m=0.003,
             open={**fingers(0.2, 0.3), **RESTING_THUMB}, closed={**fingers(0.4, 1.55), **RESTING_THUMB},
             closing=("FF", "MF", "RF", "LF"), wrap_axis=True)
_PINCH = dict(groups=("thumb_tip", "index_tip", "middle_tip"), anchor="index_tip", standoff_m=0.0,
              open={**fingers(0.5, 0.5, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **SPREAD_THUMB},
              closed={**fingers(1.2, 1.2, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **OPPOSED_THUMB},
              closing=("FF", "MF"))
ACTION_SHAPES = {
    HANDLE_GRASP: ActionShape(**_POWER),
    WRAP_GRASP: ActionShape(**_POWER),
    TWIST: ActionShape(**_PINCH),
    PRESS: ActionShape(("index_tip",), "index_tip", 0.002,
                       open={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB},
                       closed={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB}),
    SUPPORT: ActionShape(("palm",), "palm", 0.002, open=dict(RESTING_THUMB), closed=dict(RESTING_THUMB)),
    # The same hook, told apart by its direction: Lift hangs the object below the hand (the fingers
    # come from above, the start normal points up), Pull draws it sideways (a horizontal normal).
    PULL: ActionShape(**_HOOK, normal_z=(-0.5, 0.5)),
    LIFT: ActionShape(**_HOOK, normal_z=(0.5, 1.0)),
    LEVER: ActionShape(("finger_pads",), "finger_pads", 0.002, open={**fingers(0.1, 0.1), **RESTING_THUMB},
                       closed={**fingers(0.1, 0.1), **RESTING_THUMB}),
    NULL: ActionShape(**{**_PINCH, "groups": ("thumb_tip", "index_tip")}),
}

CONTACT_M = metrics.CONTACT_THRESHOLD_M
CLOSING_LEVELS = 16        # steps from the open to the closed shape
TOUCH_M = -0.0005         # a closing finger stops when its collision geometry just presses into the surface
FREE_SPACE_M = 0.03        # a start point needs this much open space along its normal
WRAP_MARGIN_M = 0.03       # wrapping starts keep this far from the part's ends along its axis
LOCAL_RADIUS_M = 0.015     # neighbourhood for the local wrap axis and radius
KNUCKLE_M = 0.095          # palm-frame height of the finger knuckles (MCP) above the palm origin
FIT_ROLLS = 12              # roll angles tried when fitting the open hand (a multiple of 2)
FIT_OFFSETS_M = (0.0, 0.003, 0.007, 0.015)  # back-offs along the approach tried when fitting
FIT_DEPTH_M = 0.002        # a fitted open hand may press this deep (its anchor is placed touching)
THUMB_GRID = (5, 4, 3, 2, 4)  # grid points per thumb joint, THJ4 … THJ0 (480 postures)
SELF_PENETRATION_M = 1e-3  # a grasp whose self-penetration energy exceeds this is rejected
HOOK_MAX_DISPLACEMENT_CM = 50.0  # a hanging object swings its centre of mass under the hook by up to
                                # its own size (a bag: 10–30 cm, measured); a dropped one falls ~490 cm in 1 s
TARGET_POINTS = 256        # target-part points per candidate
OBJECT_POINTS = 256        # object points tested against the hand primitives
PENETRATION_POINTS = 512   # hand surface points tested against the object SDF
WEIGHTS = dict(contact=10.0, penetration=200.0, prior=0.02)
LEARNING_RATES = dict(trans=3e-4, rot=2e-3, joints=1e-2)  # small steps: refinement, not search
SNAPSHOT_EVERY = 5         # optimisation steps between the iterates `judge` may fall back to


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
    approach: torch.Tensor     # (B, 3) outward surface normal at the start point
    anchor: torch.Tensor       # (B, 3) where the action's anchor was placed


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
        # Clearance uses the collision primitives (not the visual surface): they are what physics sees.
        self.hand_prims = hand.primitives.select([i for i, k in enumerate(hand.primitives.kinds) if k != "mesh"])
        self.chain_prims = {f: torch.nonzero(torch.isin(self.hand_prims.link, self._links(ls)))[:, 0]
                            for f, ls in CHAINS.items()}
        self.object_points = torch.tensor(points, dtype=torch.float32)[None]
        thumb = self._links(CHAINS["TH"])
        self.thumb_prims = self.hand_prims.select(torch.nonzero(torch.isin(self.hand_prims.link, thumb))[:, 0].tolist())
        self.thumb_pads = self.group_points[self.group_names.index("thumb_tip")]  # counts for "thumb" too
        self.finger_pads = torch.nonzero(pad & torch.isin(hand.surface.link, self._links(
            ("ffmiddle", "ffdistal", "mfmiddle", "mfdistal", "rfmiddle", "rfdistal"))))[:, 0]
        self.thumb_joints = torch.tensor([hand.joint_names.index(f"THJ{i}") for i in range(4, -1, -1)])
        lo, hi = hand.lower[self.thumb_joints], hand.upper[self.thumb_joints]
        axes = [torch.linspace(float(a), float(b), n) for a, b, n in zip(lo, hi, THUMB_GRID)]
        self.thumb_grid = torch.cartesian_prod(*axes)                   # (G, 5): THJ4 … THJ0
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
            pool = self._start_pool(action, idx)
            for start in pool[_farthest_points(self.points[pool], count, rng)]:
                rows.append(self._place(action, part, start, idx, rng))
        trans, rot, q_open, q_closed, targets, groups, actions, parts, approach, anchor = zip(*rows)
        q_open = torch.stack(q_open)
        return Candidates(torch.stack(trans), matrix_to_rot6d(torch.stack(rot)), self.hand.reduce(q_open),
                          torch.stack(q_closed), torch.stack(targets), torch.stack(groups),
                          np.array(actions), np.array(parts, dtype=object), q_open, torch.stack(approach),
                          torch.stack(anchor))

    def _start_pool(self, action, idx: np.ndarray) -> np.ndarray:
        """The part points a hand can be placed at: facing the action's direction (`normal_z`), open
        space in front of them (not an inner wall or a gap), and for wrapping actions away from the
        part's ends along its axis, so the hand's width stays on the part. Falls back to all the
        part's points facing the right way (or, failing that, all its points) when too few qualify."""
        lo, hi = ACTION_SHAPES[action].normal_z
        facing = (self.normals[idx, 2] >= lo) & (self.normals[idx, 2] <= hi)
        if facing.sum() >= max(4, len(idx) // 20):
            idx = idx[facing]
        x, n = self.points[idx], self.normals[idx]
        free = ((self.sdf.signed_distance(x + FREE_SPACE_M * n) > 0.6 * FREE_SPACE_M)
                & (self.sdf.signed_distance(x + 2 * FREE_SPACE_M * n) > 1.2 * FREE_SPACE_M))
        if ACTION_SHAPES[action].wrap_axis:
            axis = _principal_axis(x) if len(idx) > 2 else np.array([0.0, 0.0, 1.0])
            t = (x - x.mean(0)) @ axis
            half = max(0.0, 0.5 * (t.max() - t.min()) - WRAP_MARGIN_M)
            free &= np.abs(t - 0.5 * (t.max() + t.min())) <= half + 0.005
        return idx[free] if free.sum() >= max(4, len(idx) // 20) else idx

    def _wrap_axis(self, start: int, part_idx: np.ndarray) -> tuple[np.ndarray, float]:
        """The axis the part's surface curls around near `start` (the direction the nearby normals
        are most perpendicular to; the part's long axis where the patch is flat) and the local radius."""
        x, n = self.points[start], self.normals[start]
        near = part_idx[np.linalg.norm(self.points[part_idx] - x, axis=1) < LOCAL_RADIUS_M]
        dn, dp = self.normals[near] - n, self.points[near] - x
        w, v = np.linalg.eigh(self.normals[near].T @ self.normals[near] / max(1, len(near)))
        long_axis = _principal_axis(self.points[part_idx])
        axis = v[:, 0] if w[0] < 0.5 * w[1] else long_axis - (long_axis @ n) * n
        radius = float((dp * dn).sum() / max((dn * dn).sum(), 1e-9))
        return axis / max(np.linalg.norm(axis), 1e-9), float(np.clip(radius, 0.003, 0.1))

    def _place(self, action, part, start, part_idx, rng):
        shape = ACTION_SHAPES[action]
        x, n = self.points[start], self.normals[start]
        shift = 0.0
        if shape.wrap_axis:
            axis, radius = self._wrap_axis(start, part_idx)
            # the part's far side level with the knuckles, so the fingers curl over it
            shift = float(np.clip(KNUCKLE_M - 2 * radius - 0.005, 0.0, 0.045))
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
        anchor_points = self.group_points[self.group_names.index(shape.anchor)]
        anchor_local = self.hand.surface_points(rest)[0, anchor_points].mean(0)
        anchor_local = anchor_local + shift * self.finger_axis
        anchor = torch.tensor(x + n * shape.standoff_m, dtype=torch.float32)
        trans = anchor - rot @ anchor_local
        targets = self.points[rng.choice(part_idx, TARGET_POINTS, replace=len(part_idx) < TARGET_POINTS)]
        groups = torch.tensor([g in shape.groups for g in self.group_names])
        return (trans, rot, q_open, q_closed, torch.tensor(targets, dtype=torch.float32), groups, action, part,
                torch.tensor(n, dtype=torch.float32), anchor)

    # -- closing --------------------------------------------------------------------------------------

    def close(self, c: Candidates) -> None:
        """Fit the open hand where its collision geometry clears the object (`_fit`), then auto-grasp:
        each closing finger moves from open towards closed, whole until any of its links comes within
        TOUCH_M of the object, then with its knuckle (MCP) frozen until the middle or distal phalanx
        does. Updates c.trans, c.rot6d and c.q_reduced in place."""
        h = self.hand
        self._fit(c)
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
        q = self._place_thumb(c, q)
        c.q_reduced = h.reduce(h.couple(q))

    def _place_thumb(self, c: Candidates, q: torch.Tensor) -> torch.Tensor:
        """For actions that need the thumb, the thumb posture (from a grid over its 5 joints) whose pads
        come closest to the target part while its collision geometry stays out of the object. Closing
        the thumb along one path misses the object more often than not: its joints swing it on a cone."""
        needs = torch.tensor([bool(set(ACTION_SHAPES[a].groups) & {"thumb", "thumb_tip"}) for a in c.action])
        if not needs.any():
            return q
        h, grid = self.hand, self.thumb_grid                               # grid: (G, 5)
        rows = torch.nonzero(needs)[:, 0]
        B, G = len(rows), len(grid)
        trial = q[rows].repeat_interleave(G, 0)                           # (B G, 24)
        trial[:, self.thumb_joints] = grid.repeat(B, 1)
        rot = rot6d_to_matrix(c.rot6d[rows]).repeat_interleave(G, 0)
        with torch.no_grad():
            poses = h.forward_kinematics(c.trans[rows].repeat_interleave(G, 0), rot, trial)
            pads = _place(poses, h.surface.link[self.thumb_pads], h.surface.points[self.thumb_pads])  # (B G, P, 3)
            targets = c.targets[rows, ::4].repeat_interleave(G, 0)
            gap, nearest = (torch.cdist(pads, targets).amin(2) + self.sdf(pads).abs()).min(1)   # (B G,)
            gap = gap.view(B, G)
            thumb_contact = pads[torch.arange(B * G), nearest].view(B, G, 3)
            fingers = _place(poses[::G], h.surface.link[self.finger_pads], h.surface.points[self.finger_pads])
            spread = (thumb_contact - fingers.mean(1)[:, None]).norm(dim=2)                        # (B, G)
            near = self.object_points[:, ::8].expand(B * G, -1, -1)
            clear = collision.primitive_distances(self.thumb_prims, poses, near).amin(1).amin(1).view(B, G)
        # Touching postures first, and among them the one that opposes the fingers most (a thumb
        # beside the index holds nothing); else the nearest.
        free = clear > TOUCH_M
        touching = free & (gap < CONTACT_M - 0.002)
        score = torch.where(touching, -spread, gap)
        score = torch.where(free & (touching == touching.any(1, keepdim=True)), score,
                            torch.full_like(score, float("inf")))
        best = self._free_of_self_collision(c, rows, q, score)
        found = torch.isfinite(score[torch.arange(B), best])
        q = q.clone()
        q[rows[found][:, None], self.thumb_joints[None]] = grid[best[found]]
        return q

    def _free_of_self_collision(self, c: Candidates, rows, q, score, k: int = 8) -> torch.Tensor:
        """Per row, the best-scoring of its k best thumb postures that does not hit the rest of the hand
        (checked on k only: the self-collision test costs as much as the whole grid search)."""
        B, h = len(rows), self.hand
        top = score.topk(k, dim=1, largest=False).indices                             # (B, k)
        trial = q[rows].repeat_interleave(k, 0)
        trial[:, self.thumb_joints] = self.thumb_grid[top.reshape(-1)]
        with torch.no_grad():
            poses = h.forward_kinematics(c.trans[rows].repeat_interleave(k, 0),
                                         rot6d_to_matrix(c.rot6d[rows]).repeat_interleave(k, 0), trial)
            hits = (h.self_penetration(poses) > SELF_PENETRATION_M).view(B, k)
        first = torch.where(hits.all(1), torch.zeros(B, dtype=torch.long), (~hits).float().argmax(1))
        return top[torch.arange(B), first]

    def _clearance(self, trans, rot, q, every: int = 1) -> torch.Tensor:
        """(N, K): for N poses, the signed distance from the object (every `every`-th of its points)
        to each of the K hand primitives, the smallest over the points."""
        with torch.no_grad():
            poses = self.hand.forward_kinematics(trans, rot, q)
            pts = self.object_points[:, ::every].expand(len(trans), -1, -1)
            return collision.primitive_distances(self.hand_prims, poses, pts).amin(1)   # (N, K)

    def _fit(self, c: Candidates) -> None:
        """Roll the open hand about the approach axis through its anchor, and back it off along the
        approach by the least of FIT_OFFSETS_M, to the pose whose collision geometry clears the object
        most. Rolling comes first so that the anchor keeps its contact; wrapping hands may only turn
        half-way (their fingers must stay across the part's axis). Updates c.trans and c.rot6d."""
        B, R, n_offsets = len(c.action), FIT_ROLLS, len(FIT_OFFSETS_M)
        angle = torch.arange(R) * (2 * np.pi / R)                                      # (R,)
        wrap = torch.tensor([ACTION_SHAPES[a].wrap_axis for a in c.action])
        allowed = ~wrap[:, None] | (torch.arange(R) % (R // 2) == 0)[None]             # (B, R)
        spin = _axis_angle(c.approach[:, None].expand(B, R, 3), angle[None].expand(B, R))  # (B, R, 3, 3)
        rot = spin @ rot6d_to_matrix(c.rot6d)[:, None]                                # (B, R, 3, 3)
        trans = c.anchor[:, None] + (spin @ (c.trans - c.anchor)[:, None, :, None])[..., 0]    # (B, R, 3)
        offsets = torch.tensor(FIT_OFFSETS_M)
        trans = trans[:, :, None] + offsets[None, None, :, None] * c.approach[:, None, None]   # (B, R, n_offsets, 3)
        rot = rot[:, :, None].expand(B, R, n_offsets, 3, 3)
        q = c.q_open[:, None, None].expand(B, R, n_offsets, -1)
        clear = self._clearance(trans.reshape(-1, 3), rot.reshape(-1, 3, 3), q.reshape(B * R * n_offsets, -1),
                                every=4).amin(1).view(B, R, n_offsets)
        clear = torch.where(allowed[:, :, None], clear, torch.full_like(clear, -np.inf))
        ok = (clear > -FIT_DEPTH_M).any(1)                                             # (B, n_offsets)
        first = torch.where(ok.any(1), ok.float().argmax(1), torch.full((B,), n_offsets - 1))
        roll = clear[torch.arange(B), :, first].argmax(1)
        c.trans = trans[torch.arange(B), roll, first]
        c.rot6d = matrix_to_rot6d(rot[torch.arange(B), roll, first])

    def _first_contact(self, c: Candidates, q: torch.Tensor, moving: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per finger, the largest share s of the way from q to the closed shape (moving joints only)
        at which the finger's collision geometry is still clear of the object: {finger: (B,) in [0, 1]}."""
        B, K = len(q), CLOSING_LEVELS
        s = torch.linspace(0, 1, K)
        path = q[:, None] + s[None, :, None] * ((c.prior - q) * moving)[:, None]          # (B, K, 24)
        clear = self._clearance(c.trans.repeat_interleave(K, 0), rot6d_to_matrix(c.rot6d).repeat_interleave(K, 0),
                                self.hand.couple(path.reshape(B * K, -1)), every=2)       # (B K, K_prims)
        out = {}
        for finger, prims in self.chain_prims.items():
            blocked = (clear[:, prims].amin(1) < TOUCH_M).view(B, K)
            first = torch.where(blocked.any(1), blocked.float().argmax(1), torch.full((B,), K))
            out[finger] = s[(first - 1).clamp(min=0)]
        return out

    # -- optimisation ---------------------------------------------------------------------------------

    def optimise(self, c: Candidates, rng: np.random.Generator) -> list[dict[str, torch.Tensor]]:
        """Adam on the energy from the closed hands; returns the iterates every SNAPSHOT_EVERY steps,
        the last first (`judge` falls back to an earlier one where the last fails the geometry)."""
        object_points = torch.tensor(self.points[rng.choice(len(self.points), OBJECT_POINTS, replace=False)],
                                     dtype=torch.float32)
        trans = c.trans.clone().requires_grad_()
        rot6d = c.rot6d.clone().requires_grad_()
        q_red = c.q_reduced.clone().requires_grad_()
        optimiser = torch.optim.Adam([
            {"params": [trans], "lr": LEARNING_RATES["trans"]},
            {"params": [rot6d], "lr": LEARNING_RATES["rot"]},
            {"params": [q_red], "lr": LEARNING_RATES["joints"]}])
        iterates = []
        for step in range(self.steps + 1):
            with torch.set_grad_enabled(step < self.steps):
                energy = self.energy(trans, rot6d, q_red, c, object_points)
            if step == self.steps or (step and step % SNAPSHOT_EVERY == 0):
                iterates.append({"trans": trans.detach().clone(), "rot": rot6d_to_matrix(rot6d.detach()),
                                 "q": self.hand.expand(q_red.detach()), "energy": energy["total"].detach()})
            if step == self.steps:
                break
            optimiser.zero_grad()
            energy["total"].sum().backward()
            optimiser.step()
        return iterates[::-1]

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
        pen_self = h.self_penetration(poses)                          # (B,)
        total = (WEIGHTS["contact"] * contact + WEIGHTS["penetration"] * (pen_hand + pen_object + pen_self)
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


def _axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) about unit axes (..., 3) by angles (...) (Rodrigues)."""
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).view(*axis.shape[:-1], 3, 3)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3) + s * k + (1 - c) * (k @ k)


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


def judge(synth: GraspSynthesizer, iterates: list[dict], c: Candidates, voxels: np.ndarray, simulator,
          max_penetration_cm3: float, max_displacement_cm: float) -> tuple[dict, list[Verdict]]:
    """Check each optimised grasp on the exact geometry (`_geometry`), and in physics: holding actions
    against gravity from 6 directions, hooks with gravity pulling the object off the fingers (−approach).
    iterates: the optimisation's snapshots, last first. A candidate is judged at the latest iterate that
    passes the geometry (pushing out of the object can cost a hook its contact: measured on faucet
    levers, 18 of 72 hooks passed after 5 steps, none after 25), at the last when none does.
    Returns the judged grasps (one iterate's row each) and their verdicts."""
    B = len(c.action)
    at = np.zeros(B, dtype=int)                       # which iterate each candidate is judged at
    geometry = _geometry(synth, iterates[0], c, np.arange(B), voxels, max_penetration_cm3)
    for k, grasp in enumerate(iterates[1:], start=1):
        failed = np.array([b for b in range(B) if geometry[b].reason])
        if not len(failed):
            break
        for b, g in zip(failed, _geometry(synth, grasp, c, failed, voxels, max_penetration_cm3)):
            if not g.reason:
                at[b], geometry[b] = k, g
    judged = {key: torch.stack([iterates[at[b]][key][b] for b in range(B)]) for key in iterates[0]}
    with torch.no_grad():
        shapes = hand_shapes(synth.hand, synth.hand.forward_kinematics(judged["trans"], judged["rot"], judged["q"]))
    verdicts = []
    for b, g in enumerate(geometry):
        displacement, held, reason = float("nan"), False, g.reason
        if not reason and c.action[b] in HOLDING_ACTIONS:
            result = simulator.test(shapes[b], give_up_cm=max_displacement_cm)
            displacement, held = float(result.displacement_cm[0]), result.held(max_displacement_cm)
            if not held:
                reason = "not held in all 6 gravity directions"
        elif not reason and c.action[b] in HOOK_ACTIONS:
            pull = -c.approach[b].numpy()[None].astype(float)
            result = simulator.test(shapes[b], directions=pull, give_up_cm=HOOK_MAX_DISPLACEMENT_CM)
            displacement = float(result.displacement_cm[0])
            if not (result.contact_kept.all() and displacement < HOOK_MAX_DISPLACEMENT_CM):
                reason = "not carried hanging from the hook"
        verdicts.append(Verdict(reason == "", reason, g.contact, g.penetration_volume_cm3, displacement, held))
    return judged, verdicts


@dataclass(frozen=True)
class Geometry:
    reason: str                  # "" when the grasp passes the geometric checks
    contact: bool
    penetration_volume_cm3: float


def _geometry(synth: GraspSynthesizer, grasp: dict, c: Candidates, rows: np.ndarray, voxels: np.ndarray,
              max_penetration_cm3: float) -> list[Geometry]:
    """The geometric checks of the grasps in `rows`, cheapest first (a grasp's penetration volume is
    measured only once its contacts pass, its self-penetration only once that passes): Null grasps
    touch only Null parts, enough finger groups on the target part, penetration volume, self-penetration."""
    from scipy.spatial import cKDTree

    h = synth.hand
    with torch.no_grad():
        poses = h.forward_kinematics(grasp["trans"][rows], grasp["rot"][rows], grasp["q"][rows])
        surface = h.surface_points(poses)
        # The grid SDF is within √3·pitch of the exact one near the surface (a 1-Lipschitz function,
        # interpolated between exact nodes), so only points it puts that close need the exact query.
        near = (synth.sdf(surface) <= CONTACT_M + np.sqrt(3) * synth.sdf.pitch).numpy()
        surface = surface.numpy()
    tree = cKDTree(synth.points)
    reasons, contact = [], []
    for i, b in enumerate(rows):
        touching = np.zeros(len(surface[i]), dtype=bool)
        touching[near[i]] = synth.sdf.signed_distance(surface[i][near[i]]) <= CONTACT_M
        touched_parts = synth.part_index[tree.query(surface[i][touching])[1]]
        target = np.atleast_1d(c.part[b])
        groups_on_target = sum(
            bool(np.isin(synth.part_index[tree.query(surface[i][idx][touching[idx]])[1]], target).any())
            for g, idx in enumerate(synth.group_points) if c.group_mask[b, g] and touching[idx].any())
        needed = max(1, int(np.ceil(0.6 * int(c.group_mask[b].sum()))))
        if c.action[b] == NULL and not np.isin(touched_parts, target).all():
            reasons.append("touches a part with an affordance")
        elif groups_on_target < needed:
            reasons.append("too few fingers on the target part")
        else:
            reasons.append("")
        contact.append(bool(touching.any()))
    volume = np.full(len(rows), np.nan)
    ok = np.flatnonzero([not r for r in reasons])
    if len(ok):
        with torch.no_grad():
            inside = h.inside(torch.tensor(voxels, dtype=torch.float32).expand(len(ok), -1, -1), poses[ok]).numpy()
        for j, i in enumerate(ok):
            volume[i] = metrics.penetration_volume_cm3(voxels, inside[j])
            if volume[i] > max_penetration_cm3:
                reasons[i] = "penetration"
    ok = np.flatnonzero([not r for r in reasons])
    if len(ok):
        with torch.no_grad():
            self_pen = h.self_penetration(poses[ok]).numpy()
        for j, i in enumerate(ok):
            if self_pen[j] > SELF_PENETRATION_M:
                reasons[i] = "self-penetration"
    return [Geometry(r, t, float(v)) for r, t, v in zip(reasons, contact, volume)]


def hand_shapes(hand: ShadowHand, poses: torch.Tensor) -> list:
    """The hand's capsules and boxes (the forearm hull left out) placed by `poses`, per grasp."""
    from hoi.physics import HandShapes

    prims = hand.primitives
    keep = [i for i, kind in enumerate(prims.kinds) if kind != "mesh"]
    rot, pos = collision.primitive_poses(prims, poses)
    kind = np.array([prims.kinds[i] for i in keep])
    size = prims.size[keep].numpy()
    return [HandShapes(kind, size, rot[b, keep].numpy(), pos[b, keep].numpy()) for b in range(len(poses))]
