"""Hand parameters a network can learn, and the differentiable layers that turn them into a hand.

    layer = hand_layer("shadowhand")
    params = layer.params_from_poses(pose_dicts)        # (n, param_dim) float32, object frame
    hand = layer(params)                                  # HandOutput: surface points, keypoints, ...

ShadowHand: root translation (3, m), the root rotation as the continuous 6-D representation (its
matrix's first two columns), the 20 independent joints (the J1/J0 tendon coupling derives the other
4; `ShadowHand.expand`): 29 values, decoded by the torch forward kinematics. A hand without a
kinematic model (graspit16) has no layer: a grasp model leaves its samples out.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from hoi.shadowhand import ShadowHand, matrix_to_rot6d, rot6d_to_matrix

LEARNABLE = ("shadowhand",)


@dataclass
class HandOutput:
    """A batch of B posed hands."""
    trans: torch.Tensor          # (B, 3) root position
    rot: torch.Tensor            # (B, 3, 3) root rotation
    q: torch.Tensor              # (B, 24) joint angles within limits, coupled
    link_poses: torch.Tensor     # (B, L, 4, 4)
    points: torch.Tensor         # (B, H, 3) surface points
    keypoints: torch.Tensor      # (B, 21, 3)


class ShadowHandLayer:
    name = "shadowhand"
    param_dim = 3 + 6 + 20

    def __init__(self, surface_points: int = 512):
        self.hand = ShadowHand.load(n_surface_points=surface_points)

    def params_from_poses(self, poses: list[dict | str]) -> np.ndarray:
        """hand_pose_json of ShadowHand samples → (n, 29) float32."""
        poses = [json.loads(p) if isinstance(p, str) else p for p in poses]
        trans = torch.tensor([p["root_trans"] for p in poses], dtype=torch.float32).reshape(-1, 3)
        rot = torch.tensor([p["root_rot"] for p in poses], dtype=torch.float32).reshape(-1, 3, 3)
        q = torch.tensor([p["q"] for p in poses], dtype=torch.float32).reshape(-1, 24)
        return torch.cat([trans, matrix_to_rot6d(rot), self.hand.reduce(q)], 1).numpy()

    def params_from_hand(self, trans: torch.Tensor, rot: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return torch.cat([trans, matrix_to_rot6d(rot), self.hand.reduce(q)], 1)

    def __call__(self, params: torch.Tensor) -> HandOutput:
        trans, rot = params[:, :3], rot6d_to_matrix(params[:, 3:9])
        q = self.hand.expand(params[:, 9:])
        poses = self.hand.forward_kinematics(trans, rot, q)
        return HandOutput(trans, rot, q, poses, self.hand.surface_points(poses), self.hand.keypoints(poses))

    def penetration_depth(self, object_points: torch.Tensor, hand: HandOutput) -> torch.Tensor:
        """(B, N, 3) object points → (B, N) how deep each lies inside the hand's collision geometry (0 outside)."""
        return (-self.hand.signed_distance(object_points, hand.link_poses, forearm=False)).clamp(min=0)

    @staticmethod
    def translate(params: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """The same hands moved by offsets (B, 3)."""
        return torch.cat([params[:, :3] + offsets, params[:, 3:]], 1)

    @staticmethod
    def rotate(params: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """The same hands with the world turned by rotations (B, 3, 3) about the origin."""
        trans = (rotations @ params[:, :3, None])[..., 0]
        rot = rotations @ rot6d_to_matrix(params[:, 3:9])
        return torch.cat([trans, matrix_to_rot6d(rot), params[:, 9:]], 1)


def hand_layer(name: str, surface_points: int = 512) -> ShadowHandLayer:
    if name not in LEARNABLE:
        raise ValueError(f"hand model {name!r} has no differentiable layer here (learnable: {', '.join(LEARNABLE)})")
    return ShadowHandLayer(surface_points)
