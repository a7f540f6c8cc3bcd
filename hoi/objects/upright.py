"""A user's object into the pose the models expect: upright, +z up (categories.py's object frame).

The affordance network is trained with random turns about +z, so only the vertical axis matters: a
mesh given y-up or x-up is turned by a fixed rotation (`--up y`), and `--up auto` guesses the vertical
from the mesh's most probable resting pose (trimesh's quasi-static stable poses: the face of the
convex hull the mesh most likely lands on when dropped). The guess is a heuristic: an object that
rests as steadily on its side or its top as on its base (a mug lands upside down as often as
upright) can come out lying down; the estimate says how sure it is.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UP_AXES = ("z", "y", "x", "auto")
# Rotation taking the named +axis to +z (right-handed, det +1).
TO_Z_UP = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),    # +90° about x
    "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),    # -90° about y
}


@dataclass(frozen=True)
class Upright:
    rotation: np.ndarray     # (3, 3): vertices @ rotation.T are z-up
    up: np.ndarray           # (3,) the mesh's own vertical, as given or estimated, in its input frame
    probability: float       # 1 for a given axis; for "auto", the chosen resting pose's probability
    how: str                 # "given" or "stable pose"


def upright(vertices: np.ndarray, faces: np.ndarray, up: str) -> Upright:
    """The rotation that stands a mesh (in its own frame and units) upright with +z up."""
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    if up != "auto":
        rotation = TO_Z_UP[up]
        return Upright(rotation, rotation.T @ np.array([0.0, 0, 1]), 1.0, "given")
    return stable_upright(vertices, faces)


def stable_upright(vertices: np.ndarray, faces: np.ndarray) -> Upright:
    """The most probable resting pose's rotation (its turn about the vertical is arbitrary)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    transforms, probabilities = trimesh.poses.compute_stable_poses(mesh)
    if len(transforms) == 0:
        raise ValueError("no stable resting pose found (is the mesh degenerate?); give the vertical with --up")
    best = int(np.argmax(probabilities))
    rotation = transforms[best][:3, :3]
    return Upright(rotation, rotation.T @ np.array([0.0, 0, 1]), float(probabilities[best]), "stable pose")


def random_rotations(n: int, kind: str, gen):
    """(n, 3, 3) float32 rotations: "yaw" uniform about the vertical axis (+z, the objects' up), "so3"
    uniform over all rotations (a normalised Gaussian quaternion), "none" the identity."""
    import torch

    if kind == "none":
        return torch.eye(3).expand(n, 3, 3).clone()
    if kind == "yaw":
        angle = torch.rand(n, generator=gen) * 2 * torch.pi
        c, s, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros(n), torch.ones(n)
        return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], 1).reshape(n, 3, 3)
    if kind == "so3":
        quaternion = torch.randn(n, 4, generator=gen)
        w, x, y, z = (quaternion / quaternion.norm(dim=1, keepdim=True)).unbind(1)
        return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(n, 3, 3)
    raise ValueError(f"rotation must be one of none, yaw, so3, got {kind!r}")
