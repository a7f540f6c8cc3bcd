"""Placing: the open hand at a start point of the target part, its anchor (palm centre, fingertips,
index tip, finger pads; stages.ingest.actions) touching the surface, the palm facing it.

Start points are spread over the part (farthest-point sampling) among those a hand can reach: facing
the action's direction, with open space in front of them, and for wrapping actions away from the
part's ends (`Placer.start_pool`). Wrapping hands are turned so that the fingers curl around the
part's local axis and shifted so that the part's far side is level with the knuckles.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hoi.grasp.energy import GraspGoal, HandPose
from hoi.grasp.judge import GraspIntent
from hoi.grasp.scene import GraspScene
from hoi.shadowhand.rotations import matrix_to_rot6d
from stages.ingest.actions import ACTION_SHAPES, joints

FREE_SPACE_M = 0.03        # a start point needs this much open space along its normal
WRAP_MARGIN_M = 0.03       # wrapping starts keep this far from the part's ends along its axis
LOCAL_RADIUS_M = 0.015     # neighbourhood for the local wrap axis and radius
KNUCKLE_M = 0.095          # palm-frame height of the finger knuckles (MCP) above the palm origin
TARGET_POINTS = 256        # target-part points per candidate
ROLL_JITTER_DEG = 15       # std of the random roll about the normal (diversity)
PALM_NORMAL = torch.tensor([0.0, -1.0, 0.0])  # the palm faces −y in the hand frame (hoi.shadowhand.surface)
FINGER_AXIS = torch.tensor([0.0, 0.0, 1.0])   # the fingers point along +z at rest


@dataclass(frozen=True)
class Placement:
    """One placed open hand and what its grasp is for."""
    trans: torch.Tensor      # (3,) palm position
    rot: torch.Tensor        # (3, 3) palm rotation
    q_open: torch.Tensor     # (24,) the action's open shape
    q_closed: torch.Tensor   # (24,) the action's closed shape: where closing heads, the energy's prior
    targets: torch.Tensor    # (T, 3) target part points
    groups: torch.Tensor     # (G,) bool: finger groups that must touch the part
    action: int
    part: int | np.ndarray   # target part index, or the Null parts' indices
    approach: torch.Tensor   # (3,) outward surface normal at the start point
    anchor: torch.Tensor     # (3,) where the action's anchor was placed


@dataclass(frozen=True)
class Candidates:
    """A batch of B grasps being built, with what each is for."""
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

    @classmethod
    def stack(cls, placements: list[Placement], hand) -> "Candidates":
        q_open = torch.stack([p.q_open for p in placements])
        return cls(torch.stack([p.trans for p in placements]),
                   matrix_to_rot6d(torch.stack([p.rot for p in placements])), hand.reduce(q_open),
                   torch.stack([p.q_closed for p in placements]), torch.stack([p.targets for p in placements]),
                   torch.stack([p.groups for p in placements]), np.array([p.action for p in placements]),
                   np.array([p.part for p in placements], dtype=object), q_open,
                   torch.stack([p.approach for p in placements]), torch.stack([p.anchor for p in placements]))

    def pose(self) -> HandPose:
        return HandPose(self.trans, self.rot6d, self.q_reduced)

    def goal(self) -> GraspGoal:
        return GraspGoal(self.targets, self.group_mask, self.prior)

    def intent(self) -> GraspIntent:
        return GraspIntent(self.action, self.part, self.group_mask, self.approach)


class Placer:
    """Places open hands on one scene's object."""

    def __init__(self, scene: GraspScene):
        self.scene = scene

    def place_all(self, requests: list[tuple[int, object, int]], rng: np.random.Generator) -> list[Placement]:
        """requests: (action, target part index or array of part indices, count) -> placements."""
        scene, placements = self.scene, []
        for action, part, count in requests:
            part_points = np.flatnonzero(np.isin(scene.part_index, part))
            pool = self.start_pool(action, part_points)
            for start in pool[farthest_points(scene.points[pool], count, rng)]:
                placements.append(self.place(action, part, start, part_points, rng))
        return placements

    def start_pool(self, action: int, part_points: np.ndarray) -> np.ndarray:
        """The part points a hand can be placed at: facing the action's direction (`normal_z`), open
        space in front of them (not an inner wall or a gap), and for wrapping actions away from the
        part's ends along its axis, so the hand's width stays on the part. Falls back to all the
        part's points facing the right way (or, failing that, all its points) when too few qualify."""
        scene, idx = self.scene, part_points
        low, high = ACTION_SHAPES[action].normal_z
        facing = (scene.normals[idx, 2] >= low) & (scene.normals[idx, 2] <= high)
        if facing.sum() >= max(4, len(idx) // 20):
            idx = idx[facing]
        x, n = scene.points[idx], scene.normals[idx]
        free = ((scene.sdf.signed_distance(x + FREE_SPACE_M * n) > 0.6 * FREE_SPACE_M)
                & (scene.sdf.signed_distance(x + 2 * FREE_SPACE_M * n) > 1.2 * FREE_SPACE_M))
        if ACTION_SHAPES[action].wrap_axis:
            axis = principal_axis(x) if len(idx) > 2 else np.array([0.0, 0.0, 1.0])
            t = (x - x.mean(0)) @ axis
            half = max(0.0, 0.5 * (t.max() - t.min()) - WRAP_MARGIN_M)
            free &= np.abs(t - 0.5 * (t.max() + t.min())) <= half + 0.005
        return idx[free] if free.sum() >= max(4, len(idx) // 20) else idx

    def wrap_axis(self, start: int, part_points: np.ndarray) -> tuple[np.ndarray, float]:
        """The axis the part's surface curls around near `start` (the direction the nearby normals
        are most perpendicular to; the part's long axis where the patch is flat) and the local radius."""
        points, normals = self.scene.points, self.scene.normals
        x, n = points[start], normals[start]
        near = part_points[np.linalg.norm(points[part_points] - x, axis=1) < LOCAL_RADIUS_M]
        dn, dp = normals[near] - n, points[near] - x
        w, v = np.linalg.eigh(normals[near].T @ normals[near] / max(1, len(near)))
        long_axis = principal_axis(points[part_points])
        axis = v[:, 0] if w[0] < 0.5 * w[1] else long_axis - (long_axis @ n) * n
        radius = float((dp * dn).sum() / max((dn * dn).sum(), 1e-9))
        return axis / max(np.linalg.norm(axis), 1e-9), float(np.clip(radius, 0.003, 0.1))

    def place(self, action: int, part, start: int, part_points: np.ndarray, rng: np.random.Generator) -> Placement:
        """The open hand of `action` with its anchor `standoff_m` off the surface at point `start`."""
        scene, shape = self.scene, ACTION_SHAPES[action]
        x, n = scene.points[start], scene.normals[start]
        shift = 0.0
        if shape.wrap_axis:
            axis, radius = self.wrap_axis(start, part_points)
            # the part's far side level with the knuckles, so the fingers curl over it
            shift = float(np.clip(KNUCKLE_M - 2 * radius - 0.005, 0.0, 0.045))
        if shape.wrap_axis and abs(axis @ n) < 0.9:
            u = np.cross(axis, n)                         # fingers curl around the long axis
        else:
            u = np.cross(n, rng.normal(size=3))
        u = u / np.linalg.norm(u) * rng.choice([-1.0, 1.0])
        u = rotate(u, n, rng.normal(0, np.radians(ROLL_JITTER_DEG)))
        rot = frame(torch.tensor(-n, dtype=torch.float32), torch.tensor(u, dtype=torch.float32),
                    PALM_NORMAL, FINGER_AXIS)
        q_open, q_closed = joints(scene.hand, shape.open), joints(scene.hand, shape.closed)
        rest = scene.hand.forward_kinematics(torch.zeros(1, 3), torch.eye(3)[None], q_open[None])
        anchor_local = scene.hand.surface_points(rest)[0, scene.group(shape.anchor)].mean(0)
        anchor_local = anchor_local + shift * FINGER_AXIS
        anchor = torch.tensor(x + n * shape.standoff_m, dtype=torch.float32)
        targets = scene.points[rng.choice(part_points, TARGET_POINTS, replace=len(part_points) < TARGET_POINTS)]
        return Placement(trans=anchor - rot @ anchor_local, rot=rot, q_open=q_open, q_closed=q_closed,
                         targets=torch.tensor(targets, dtype=torch.float32),
                         groups=torch.tensor([g in shape.groups for g in scene.group_names]),
                         action=action, part=part, approach=torch.tensor(n, dtype=torch.float32), anchor=anchor)


def farthest_points(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of `count` well-spread points (greedy farthest-point sampling from a random start)."""
    chosen = [int(rng.integers(len(points)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(dist.argmax()))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def principal_axis(points: np.ndarray) -> np.ndarray:
    centred = points - points.mean(0)
    return np.linalg.svd(centred, full_matrices=False)[2][0]


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of v about a unit axis."""
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * (axis @ v) * (1 - np.cos(angle))


def frame(world_a: torch.Tensor, world_b: torch.Tensor, local_a: torch.Tensor, local_b: torch.Tensor) -> torch.Tensor:
    """The rotation R with R local_a = world_a and R local_b ≈ world_b (a, b orthogonal unit vectors)."""
    def basis(a, b):
        b = b - (a @ b) * a
        b = b / b.norm()
        return torch.stack([a, b, torch.linalg.cross(a, b)], dim=1)

    return basis(world_a, world_b) @ basis(local_a, local_b).T
