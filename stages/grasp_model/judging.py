"""Generated grasps judged with the code ingest judges its own with (hoi.grasp.judge), plus the
figures the paper reports for every grasp whether or not it passes: penetration volume and depth,
simulation displacement, contact, and the share of the contacts on the instructed part."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hoi import metrics
from hoi.grasp.intent import group_mask, no_grasp_verdict
from hoi.grasp.judge import CONTACT_M, GraspIntent, Limits, hand_shapes, judge
from hoi.grasp.scene import GraspScene
from hoi.physics import DIRECTIONS, GraspSimulator
from schemas.taxonomy import HOLDING_ACTIONS, NO_GRASP

APPROACH_M = 0.01        # object points this near the hand give a grasp's approach direction
PART_HIT_SHARE = 0.5     # a grasp hits the instructed part when this share of its contacts lie on it
TARGET_POINTS = 64       # refinement: predicted-region points the energy's contact term pulls towards
REGION_THRESHOLD = 0.5   # the predicted affordance region: map ≥ this
OBJECT_POINTS = 256      # refinement: object points tested against the hand (as ingest's synthesis)


@dataclass(frozen=True)
class GraspResult:
    accepted: bool              # ingest's judge: fingers on the part, penetration, self-penetration, physics
    reason: str                 # why not ("" when accepted)
    contact: bool               # any hand point within 5 mm of the object or inside it
    penetration_volume_cm3: float
    max_depth_mm: float         # deepest hand surface point inside the object
    displacement_cm: float      # holding actions: the object's move under −z gravity in 1 s (NaN otherwise)
    held_6dir: bool
    part_share: float           # share of the touching hand points whose nearest object point is on the target part
    part_hit: bool


class ObjectJudge:
    """One object in its own frame (metres): its surface sample with parts, SDF, voxels and physics."""

    def __init__(self, hand, mesh, points, normals, part_index, convex_pieces, limits: Limits):
        from hoi.objects.sdf import ObjectSDF

        self.sdf = ObjectSDF(mesh)
        self.scene = GraspScene(hand, points, normals, part_index, self.sdf)
        voxels = metrics.voxel_centres(mesh.bounds)
        self.voxels = voxels[self.sdf.contains(voxels)]
        self.pieces, self.centre_of_mass, self.limits = convex_pieces, np.asarray(mesh.center_mass), limits

    def judge(self, trans: torch.Tensor, rot: torch.Tensor, q: torch.Tensor, actions: np.ndarray,
              targets: list[np.ndarray], physics: bool = True) -> list[GraspResult]:
        """trans (B, 3), rot (B, 3, 3), q (B, 24); actions (B,); targets: per grasp the target part indices.
        Without physics the holding and hook tests are skipped (accepted then means the geometry passed)."""
        from scipy.spatial import cKDTree

        hand, scene = self.scene.hand, self.scene
        with torch.no_grad():
            poses = hand.forward_kinematics(trans, rot, q)
            surface = hand.surface_points(poses)                                      # (B, H, 3)
            inside = hand.inside(torch.tensor(self.voxels, dtype=torch.float32).expand(len(q), -1, -1), poses).numpy()
        surface = surface.numpy()
        sdf = np.stack([self.sdf.signed_distance(s) for s in surface])                 # (B, H)
        tree = cKDTree(scene.points)
        shares, approach = [], []
        for b in range(len(q)):
            touching = sdf[b] <= CONTACT_M
            parts = scene.part_index[tree.query(surface[b][touching])[1]] if touching.any() else np.zeros(0, int)
            shares.append(float(np.isin(parts, targets[b]).mean()) if len(parts) else 0.0)
            approach.append(self._approach(surface[b], tree))
        intent = GraspIntent(np.asarray(actions), np.array(list(targets) + [None], dtype=object)[:-1],
                             group_mask(actions), torch.tensor(np.array(approach), dtype=torch.float32))
        grasp = {"trans": trans, "rot": rot, "q": q, "energy": torch.zeros(len(q))}
        simulator = GraspSimulator(self.pieces, self.centre_of_mass) if physics else None
        try:
            if physics:
                _, verdicts = judge(scene, [grasp], intent, self.voxels, simulator, self.limits)
            else:
                verdicts = _geometry_only(scene, grasp, intent, self.voxels, self.limits)
            out = []
            for b, v in enumerate(verdicts):
                displacement = v.sim_displacement_cm
                if physics and actions[b] in HOLDING_ACTIONS and np.isnan(displacement):
                    shapes = hand_shapes(hand, poses[b:b + 1])[0]
                    displacement = float(simulator.test(shapes, directions=DIRECTIONS[:1]).displacement_cm[0])
                contact = bool((sdf[b] <= CONTACT_M).any())
                accepted, reason = no_grasp_verdict(contact) if actions[b] == NO_GRASP else (v.accepted, v.reason)
                out.append(GraspResult(accepted, reason, contact,
                                       metrics.penetration_volume_cm3(self.voxels, inside[b]),
                                       float(max(0.0, -sdf[b].min()) * 1000), displacement, v.held_6dir,
                                       shares[b], bool(shares[b] >= PART_HIT_SHARE)))
            return out
        finally:
            if simulator is not None:
                simulator.close()

    def finger_pads(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per finger group (GraspScene.group_names) the judge's pad points: their links (P,) and positions
        in them (P, 3)."""
        surface = self.scene.hand.surface
        return [(surface.link[idx], surface.points[idx]) for idx in self.scene.group_points]

    def refine(self, trans, rot, q, actions: np.ndarray, regions: list[np.ndarray], steps: int, weights,
               rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Ingest's grasp energy (hoi.grasp.energy) run for `steps` from each grasp, pulling the action's
        finger groups onto its region (per grasp (n, 3) object points: the predicted affordance region,
        never the part labels), the grasp's own joints as the prior: {trans, rot, q} of the last iterate."""
        from hoi.grasp.energy import GraspEnergy, GraspGoal, HandPose, refine
        from hoi.shadowhand import matrix_to_rot6d

        scene, hand = self.scene, self.scene.hand
        goal_points = np.stack([region[rng.choice(len(region), TARGET_POINTS)] for region in regions])
        goal = GraspGoal(torch.tensor(goal_points, dtype=torch.float32), group_mask(actions), q)
        start = HandPose(trans, matrix_to_rot6d(rot), hand.reduce(q))
        object_points = torch.tensor(scene.points[rng.choice(len(scene.points), OBJECT_POINTS)], dtype=torch.float32)
        last = refine(GraspEnergy(scene, weights), start, goal, object_points, steps)[0]
        return {k: last[k] for k in ("trans", "rot", "q")}

    def _approach(self, surface: np.ndarray, tree) -> np.ndarray:
        """The outward normal of the object where the hand is: the mean normal of the object points
        within APPROACH_M of the hand (else of the point nearest the hand's centre)."""
        near = tree.query_ball_point(surface, APPROACH_M)
        idx = sorted({i for row in near for i in row}) or [int(tree.query(surface.mean(0))[1])]
        normal = self.scene.normals[idx].mean(0)
        return normal / max(np.linalg.norm(normal), 1e-9)


def affordance_region(affordance: np.ndarray) -> np.ndarray:
    """The points a predicted map (n,) says afford the action: map ≥ REGION_THRESHOLD, else its top tenth."""
    region = affordance >= REGION_THRESHOLD
    if not region.any():
        region[np.argsort(affordance)[-max(1, len(affordance) // 10):]] = True
    return region


def _geometry_only(scene, grasp, intent, voxels, limits):
    from hoi.grasp.judge import Verdict, geometry

    checks = geometry(scene, grasp, intent, np.arange(len(intent.action)), voxels, limits.max_penetration_cm3)
    return [Verdict(c.reason == "", c.reason, c.contact, c.penetration_volume_cm3, float("nan"), False)
            for c in checks]
