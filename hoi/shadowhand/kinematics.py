"""Batched, differentiable forward kinematics of the ShadowHand tree (torch).

Root frame: the PALM link frame (MuJoCo body `robot0:palm`, a right hand): origin on the WRJ0 wrist
axis at the base of the palm, +z along the middle finger, -y out of the palm (the side the fingers
curl to), +x towards the thumb and index finger. `forward` places the palm at the given pose; the
wrist and forearm links (above the palm in the MJCF tree) are placed from it through the inverse wrist
joints.
"""
from dataclasses import dataclass

import numpy as np
import torch

from hoi.shadowhand.mjcf import HandSpec
from hoi.shadowhand.rotations import axis_angle_rotations, make_pose, quat_to_matrix

ROOT_LINK = "palm"


@dataclass(frozen=True)
class KinematicTree:
    parent: torch.Tensor  # (L,) long, -1 for the MJCF root (forearm)
    joint: torch.Tensor  # (L,) long joint moving each link; J (one past the last) for none
    rest_rot: torch.Tensor  # (L, 3, 3) link frame in its parent frame at zero joint angles
    rest_pos: torch.Tensor  # (L, 3)
    axis: torch.Tensor  # (J, 3) hinge axes in their link frames
    levels: tuple[torch.Tensor, ...]  # link indices by depth 1, 2, ...: each level only needs the last
    root: int  # index of the palm link

    @staticmethod
    def from_spec(spec: HandSpec) -> "KinematicTree":
        links = spec.links
        if links[0].parent != -1 or any(link.parent >= i for i, link in enumerate(links)):
            raise ValueError("links must be in topological order with the root first")
        depth = [0] * len(links)
        for i, link in enumerate(links[1:], 1):
            depth[i] = depth[link.parent] + 1
        levels = tuple(torch.tensor([i for i, d in enumerate(depth) if d == k]) for k in range(1, max(depth) + 1))
        n_joints = len(spec.joints)
        f64 = dict(dtype=torch.float64)
        return KinematicTree(
            parent=torch.tensor([link.parent for link in links]),
            joint=torch.tensor([link.joint if link.joint >= 0 else n_joints for link in links]),
            rest_rot=quat_to_matrix(torch.tensor(np.stack([link.quat for link in links]), **f64)),
            rest_pos=torch.tensor(np.stack([link.pos for link in links]), **f64),
            axis=torch.tensor(np.stack([j.axis for j in spec.joints]), **f64),
            levels=levels, root=[link.name for link in links].index(ROOT_LINK))


def forward(tree: KinematicTree, root_trans: torch.Tensor, root_rot: torch.Tensor,
            q: torch.Tensor) -> torch.Tensor:
    """Palm pose (root_trans (B, 3), root_rot (B, 3, 3)) and joint angles q (B, J) -> link world poses
    (B, L, 4, 4), links in `ShadowHand.link_names` order."""
    rot_fk, pos_fk = chain(tree, q)  # in the forearm frame
    # world = palm_world @ inverse(palm in forearm) @ link in forearm
    rot_a = root_rot @ rot_fk[:, tree.root].transpose(-1, -2)  # (B, 3, 3)
    pos_a = root_trans - (rot_a @ pos_fk[:, tree.root, :, None])[..., 0]  # (B, 3)
    rot = rot_a[:, None] @ rot_fk  # (B, L, 3, 3)
    pos = (rot_a[:, None] @ pos_fk[..., None])[..., 0] + pos_a[:, None]  # (B, L, 3)
    return make_pose(rot, pos)


def chain(tree: KinematicTree, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """q (B, J) -> link rotations (B, L, 3, 3) and positions (B, L, 3) in the forearm (MJCF root) frame."""
    if q.ndim != 2 or q.shape[1] != tree.axis.shape[0]:
        raise ValueError(f"joint angles must be (B, {tree.axis.shape[0]}), got {tuple(q.shape)}")
    batch = q.shape[0]
    joint_rot = axis_angle_rotations(tree.axis, q)  # (B, J, 3, 3)
    eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(batch, 1, 3, 3)
    local_rot = tree.rest_rot @ torch.cat([joint_rot, eye], dim=1)[:, tree.joint]  # (B, L, 3, 3)
    rot = torch.eye(3, dtype=q.dtype, device=q.device).expand_as(local_rot).clone()  # root: identity
    pos = torch.zeros(batch, local_rot.shape[1], 3, dtype=q.dtype, device=q.device)
    for idx in tree.levels:
        parent = tree.parent[idx]
        parent_rot = rot[:, parent]  # (B, n, 3, 3)
        rot = rot.index_copy(1, idx, parent_rot @ local_rot[:, idx])
        pos = pos.index_copy(1, idx, (parent_rot @ tree.rest_pos[idx, :, None])[..., 0] + pos[:, parent])
    return rot, pos
