"""The hand models that samples can use, named per sample by ingest's `hand_model` column.

    shadowhand  the synthetic world's hand (hoi.shadowhand): palm pose + 24 joint angles
    mano        OakInk, GRAB, HO-3D (hoi.mano): 48 axis-angle + 10 shape + 3 translation
    graspit16   AffordPose's GraspIt port of the MANO hand: palm pose + 16 joint values; its mesh comes
                with every sample, so there is no kinematic model to load and no keypoints

Every sample carries hand surface points in the object frame, so stages that only need points
(classifiers, per-point affordance) treat all hand models alike; the classifier also reads the hand's
root orientation (`root_rotation`), which every model has. A stage that learns hand parameters (the
grasp model) works per hand model through `pose_vector` / `pose_from_vector`.
`hand_pose_json` holds, per model, exactly the keys of `HandModel.pose_fields`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HandModel:
    name: str
    pose_fields: tuple[tuple[str, int], ...]   # (key in hand_pose_json, length), in vector order
    has_keypoints: bool                         # False: samples' keypoints are NaN
    rotation: tuple[str, str]                   # (key, "matrix" | "axis_angle" | "quat_wxyz"): root orientation
    doc: str

    @property
    def pose_dim(self) -> int:
        return sum(n for _, n in self.pose_fields)

    def pose_vector(self, pose: dict | str) -> np.ndarray:
        """The flat parameter vector (pose_dim,) float32 of one sample's hand_pose_json."""
        pose = json.loads(pose) if isinstance(pose, str) else pose
        return np.concatenate([self._field(pose, key, n) for key, n in self.pose_fields])

    def root_rotation(self, pose: dict | str) -> np.ndarray:
        """(3, 3) float64: the hand's root frame (palm or wrist) in the object frame, column i = its axis i."""
        from scipy.spatial.transform import Rotation

        pose = json.loads(pose) if isinstance(pose, str) else pose
        key, kind = self.rotation
        value = self._field(pose, key, dict(self.pose_fields)[key]).astype(np.float64)
        if kind == "matrix":
            return value.reshape(3, 3)
        if kind == "axis_angle":
            return Rotation.from_rotvec(value).as_matrix()
        w, x, y, z = value
        return Rotation.from_quat([x, y, z, w]).as_matrix()

    def _field(self, pose: dict, key: str, n: int) -> np.ndarray:
        if key not in pose:
            raise ValueError(f"{self.name} hand pose: field {key!r} is missing (has {sorted(pose)})")
        value = np.asarray(pose[key], dtype=np.float32).reshape(-1)
        if value.size != n:
            raise ValueError(f"{self.name} hand pose: field {key!r} has {value.size} values, expected {n}")
        return value

    def pose_from_vector(self, vector) -> dict:
        """Inverse of pose_vector: {key: list of floats}."""
        vector = np.asarray(vector, dtype=np.float64).reshape(-1)
        if vector.size != self.pose_dim:
            raise ValueError(f"{self.name} hand pose: vector has {vector.size} values, expected {self.pose_dim}")
        out, start = {}, 0
        for key, n in self.pose_fields:
            out[key] = vector[start:start + n].tolist()
            start += n
        return out


HAND_MODELS: dict[str, HandModel] = {
    "shadowhand": HandModel("shadowhand", (("root_trans", 3), ("root_rot", 9), ("q", 24)), True,
                            ("root_rot", "matrix"),
                            "ShadowHand: palm position (m), palm rotation matrix (row-major), 24 joint angles (rad)"),
    "mano": HandModel("mano", (("global_orient", 3), ("hand_pose", 45), ("betas", 10), ("transl", 3)), True,
                      ("global_orient", "axis_angle"),
                      "MANO, smplx convention, flat hand mean: root axis-angle, 15×3 finger axis-angle, "
                      "10 shape coefficients, translation (m)"),
    "graspit16": HandModel("graspit16", (("root_trans", 3), ("root_quat_wxyz", 4), ("dofs", 16)), False,
                           ("root_quat_wxyz", "quat_wxyz"),
                           "GraspIt MANO port (AffordPose): palm position (m), palm quaternion (w, x, y, z), "
                           "16 joint values (rad)"),
}


def hand_model(name: str) -> HandModel:
    try:
        return HAND_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown hand model {name!r}; expected one of {', '.join(HAND_MODELS)}") from None


def by_hand_model(samples: list[dict]) -> dict[str, list[dict]]:
    """Samples grouped by their hand model (the grasp model trains one model per group)."""
    groups: dict[str, list[dict]] = {}
    for s in samples:
        groups.setdefault(hand_model(s["hand_model"]).name, []).append(s)
    return groups


class SurfaceSampler:
    """Fixed points on a triangle mesh (faces and barycentric weights drawn once, area-weighted on a
    reference pose), so the same points follow the surface of every posed copy of it."""

    def __init__(self, faces: np.ndarray, reference: np.ndarray, n: int, rng):
        tri = reference[faces]                                                  # (F, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        if not area.sum() > 0:
            raise ValueError("hand mesh has no area")
        self.face_index = rng.choice(len(faces), n, p=area / area.sum())       # (n,)
        self.faces = faces[self.face_index]                                     # (n, 3)
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        self.bary = np.stack([1 - u - v, u, v], 1)                              # (n, 3)

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """(..., V, 3) posed vertices → (..., n, 3) surface points."""
        return np.einsum("...nkc,nk->...nc", vertices[..., self.faces, :], self.bary)
