"""The grasp energy and its refinement by Adam.

    E = w_c E_contact + w_p (E_pen_hand + E_pen_object + E_pen_self) + w_q E_prior

E_contact: for each finger group a grasp needs, min over the group's pad points of (distance to the
target points + |object SDF|): the pad nearest the target, on the surface. E_pen_hand: depth of hand
surface points inside the object (its SDF grid). E_pen_object: depth of object points inside the
hand's collision primitives. E_pen_self: the hand's self-penetration (hoi.shadowhand.self_collision).
E_prior: squared distance of the joints to a prior shape. Joint limits and the J1/J0 tendon coupling
hold by construction (`ShadowHand.expand`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from hoi.grasp.scene import GraspScene, points_on_links
from hoi.shadowhand.rotations import rot6d_to_matrix

PENETRATION_POINTS = 512   # hand surface points tested against the object SDF
LEARNING_RATES = dict(trans=3e-4, rot=2e-3, joints=1e-2)  # small steps: refinement, not search
SNAPSHOT_EVERY = 5         # optimisation steps between the iterates a judge may fall back to


@dataclass(frozen=True)
class EnergyWeights:
    contact: float       # w_c
    penetration: float   # w_p
    prior: float         # w_q


@dataclass(frozen=True)
class GraspGoal:
    """What the energy pulls a batch of B grasps towards."""
    targets: torch.Tensor     # (B, T, 3) target points on the object
    group_mask: torch.Tensor  # (B, G) which finger groups (GraspScene.group_names) must touch them
    prior: torch.Tensor       # (B, 24) the joint angles E_prior pulls towards


@dataclass(frozen=True)
class HandPose:
    """A batch of B hand poses in the object frame, as the optimiser holds them."""
    trans: torch.Tensor       # (B, 3) palm position
    rot6d: torch.Tensor       # (B, 6) palm rotation
    q_reduced: torch.Tensor   # (B, 20) independent joints (ShadowHand.reduce)


class GraspEnergy:
    """E for grasps on one scene; `terms` gives the total and its parts per grasp."""

    def __init__(self, scene: GraspScene, weights: EnergyWeights):
        self.scene, self.weights = scene, weights
        surface = scene.hand.surface
        every = max(1, len(surface.link) // PENETRATION_POINTS)
        self.penetration_link = surface.link[::every]      # (P',) hand points tested against the SDF
        self.penetration_local = surface.points[::every]   # (P', 3) in their links' frames

    def terms(self, trans, rot6d, q_reduced, goal: GraspGoal, object_points) -> dict[str, torch.Tensor]:
        """trans (B, 3), rot6d (B, 6), q_reduced (B, 20), object_points (O, 3) -> {total, contact,
        penetration}, each (B,); penetration is E_pen_hand + E_pen_object (self-penetration apart)."""
        hand, sdf, weights = self.scene.hand, self.scene.sdf, self.weights
        q = hand.expand(q_reduced)                                       # (B, 24) within limits, coupled
        poses = hand.forward_kinematics(trans, rot6d_to_matrix(rot6d), q)  # (B, L, 4, 4)
        contact = torch.zeros(len(q))
        for g, idx in enumerate(self.scene.group_points):
            if not goal.group_mask[:, g].any():
                continue
            pads = points_on_links(poses, hand.surface.link[idx], hand.surface.points[idx])  # (B, P_g, 3)
            to_target = torch.cdist(pads, goal.targets).amin(2)         # (B, P_g)
            gap = sdf(pads).abs()                                        # (B, P_g) to the surface
            contact = contact + goal.group_mask[:, g] * (to_target + gap).amin(1)
        surface = points_on_links(poses, self.penetration_link, self.penetration_local)  # (B, P', 3)
        pen_hand = (-sdf(surface)).clamp(min=0).sum(1)                   # (B,)
        pen_object = (-hand.signed_distance(object_points.expand(len(q), -1, -1), poses, forearm=False)
                      ).clamp(min=0).sum(1)
        prior = ((q - goal.prior) ** 2).sum(1)
        pen_self = hand.self_penetration(poses)                          # (B,)
        total = (weights.contact * contact + weights.penetration * (pen_hand + pen_object + pen_self)
                 + weights.prior * prior)
        return {"total": total, "contact": contact, "penetration": pen_hand + pen_object}


def refine(energy: GraspEnergy, start: HandPose, goal: GraspGoal, object_points: torch.Tensor,
           steps: int) -> list[dict[str, torch.Tensor]]:
    """Adam on E from `start` for `steps` steps (one learning rate per pose part, LEARNING_RATES).
    Returns the iterates every SNAPSHOT_EVERY steps and the last, the last first, each
    {trans (B, 3), rot (B, 3, 3), q (B, 24), energy (B,)}: a judge falls back to an earlier one where
    the last fails its checks."""
    hand = energy.scene.hand
    trans = start.trans.clone().requires_grad_()
    rot6d = start.rot6d.clone().requires_grad_()
    q_reduced = start.q_reduced.clone().requires_grad_()
    optimiser = torch.optim.Adam([
        {"params": [trans], "lr": LEARNING_RATES["trans"]},
        {"params": [rot6d], "lr": LEARNING_RATES["rot"]},
        {"params": [q_reduced], "lr": LEARNING_RATES["joints"]}])
    iterates = []
    for step in range(steps + 1):
        with torch.set_grad_enabled(step < steps):
            terms = energy.terms(trans, rot6d, q_reduced, goal, object_points)
        if step == steps or (step and step % SNAPSHOT_EVERY == 0):
            iterates.append({"trans": trans.detach().clone(), "rot": rot6d_to_matrix(rot6d.detach()),
                             "q": hand.expand(q_reduced.detach()), "energy": terms["total"].detach()})
        if step == steps:
            break
        optimiser.zero_grad()
        terms["total"].sum().backward()
        optimiser.step()
    return iterates[::-1]
