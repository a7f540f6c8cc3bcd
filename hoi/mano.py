"""MANO (Romero, Tzionas and Black 2017): the model file, read without chumpy and without running
pickled code, and a batched torch linear-blend-skinning layer.

    model = MANOModel.load(model_path())          # --mano-model PATH or $GRASPLINE_MANO_MODEL
    layer = MANOLayer(model)
    out = layer(global_orient, hand_pose, betas, transl)   # out.vertices (B, 778, 3), out.joints (B, 21, 3)

`hand_pose` is 45 axis-angle values (15 joints × 3) or k < 45 PCA coefficients of `hands_components`;
`flat_hand_mean=False` adds `hands_mean` (MANO's mean pose), True keeps it out (the flat hand the
datasets we read use). Output follows the smplx convention: the global rotation turns the hand about
its root joint J0, then `transl` is added, so v = R (v_rest − J0) + J0 + transl for a rigid hand.
Joints come in the 21-keypoint order of `JOINT_ORDER` (wrist, then thumb, index, middle, ring, little
from base to tip: the order of `hoi.shadowhand.KEYPOINT_NAMES`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from schemas.errors import DatasetError

# numpy and torch are imported where used: planning a run reads `model_path` without loading them
if TYPE_CHECKING:
    import numpy as np
    import torch

MODEL_ENV = "GRASPLINE_MANO_MODEL"
MODEL_FLAG = "--mano-model"
N_VERTICES, N_JOINTS, N_BETAS, N_FACES = 778, 16, 10, 1538
# MANO's 16 joints are wrist, index 1-3, middle 1-3, little 1-3, ring 1-3, thumb 1-3; the five
# fingertips are vertices (thumb, index, middle, ring, little) appended as joints 16-20.
FINGERTIP_VERTICES = (745, 317, 444, 556, 673)
JOINT_ORDER = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
FIELDS = {
    "v_template": (N_VERTICES, 3), "shapedirs": (N_VERTICES, 3, N_BETAS),
    "posedirs": (N_VERTICES, 3, 9 * (N_JOINTS - 1)),
    "J_regressor": (N_JOINTS, N_VERTICES), "weights": (N_VERTICES, N_JOINTS), "f": (N_FACES, 3),
    "kintree_table": (2, N_JOINTS), "hands_components": (45, 45), "hands_mean": (45,),
}


class MANOModelMissing(DatasetError):
    pass


def model_path(explicit: str | os.PathLike | None = None) -> Path:
    """The MANO model file: `explicit`, else $GRASPLINE_MANO_MODEL; a plain error when neither names a file."""
    value = explicit or os.environ.get(MODEL_ENV)
    hint = (f"pass {MODEL_FLAG} PATH/MANO_RIGHT.pkl or set {MODEL_ENV} (MANO cannot be shipped: "
            f"download MANO_RIGHT.pkl from https://mano.is.tue.mpg.de)")
    if not value:
        raise MANOModelMissing(f"the MANO hand model is needed and none was given: {hint}")
    path = Path(value).expanduser()
    if not path.is_file():
        raise MANOModelMissing(f"the MANO hand model {path} does not exist: {hint}")
    return path.resolve()


@dataclass(frozen=True)
class MANOModel:
    """The arrays of MANO_RIGHT.pkl, checked for shape and finiteness, J_regressor made dense."""

    path: Path
    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    f: np.ndarray
    parents: tuple[int, ...]
    hands_components: np.ndarray
    hands_mean: np.ndarray

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MANOModel":
        import numpy as np

        from hoi import safe_pickle

        path = Path(path)
        data = safe_pickle.load(path)
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a dict of MANO arrays, got {type(data).__name__}")
        arrays = {name: _field(data, name, shape, path) for name, shape in FIELDS.items()}
        parents = arrays.pop("kintree_table")[0].astype(np.int64)
        parents[0] = -1  # the root's parent is stored as 2**32 − 1
        if any(not 0 <= p < k for k, p in enumerate(parents) if k):
            raise ValueError(f"{path}: field 'kintree_table': every joint but the root needs an earlier parent, "
                             f"got {parents.tolist()}")
        arrays["f"] = arrays["f"].astype(np.int64)
        if arrays["f"].min() < 0 or arrays["f"].max() >= N_VERTICES:
            raise ValueError(f"{path}: field 'f': vertex indices must lie in [0, {N_VERTICES})")
        return cls(path=path, parents=tuple(int(p) for p in parents), **arrays)


def _field(data: dict, name: str, shape: tuple, path: Path) -> np.ndarray:
    import numpy as np

    if name not in data:
        raise ValueError(f"{path}: field {name!r} is missing")
    value = data[name]
    if hasattr(value, "toarray"):   # scipy sparse (J_regressor)
        value = value.toarray()
    try:
        value = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: field {name!r} is not numeric ({type(data[name]).__name__})") from None
    if value.shape != shape:
        raise ValueError(f"{path}: field {name!r} has shape {value.shape}, expected {shape}")
    if name != "kintree_table" and not np.isfinite(value).all():
        raise ValueError(f"{path}: field {name!r} holds NaN or infinite values")
    return value


@dataclass(frozen=True)
class MANOOutput:
    vertices: torch.Tensor      # (B, 778, 3)
    joints: torch.Tensor        # (B, 21, 3) in JOINT_ORDER
    rest_joints: torch.Tensor   # (B, 16, 3) J(β): the shaped hand's joints before posing


class MANOLayer:
    """Batched MANO: blend shapes, pose correctives, and linear blend skinning (eq. 1–3 of the paper)."""

    def __init__(self, model: MANOModel, dtype=None):
        import torch

        dtype = dtype or torch.float32

        def t(a):
            return torch.as_tensor(a, dtype=dtype)

        self.v_template = t(model.v_template)            # (V, 3)
        self.shapedirs = t(model.shapedirs)              # (V, 3, 10)
        self.posedirs = t(model.posedirs)                # (V, 3, 135)
        self.J_regressor = t(model.J_regressor)          # (16, V)
        self.weights = t(model.weights)                  # (V, 16)
        self.components = t(model.hands_components)      # (45, 45): rows are PCA components
        self.mean = t(model.hands_mean)                  # (45,)
        self.faces = torch.as_tensor(model.f, dtype=torch.long)
        self.parents = model.parents
        self.dtype = dtype

    def full_pose(self, hand_pose: torch.Tensor, flat_hand_mean: bool = True) -> torch.Tensor:
        """(B, 45) axis-angle of the 15 finger joints from (B, 45) axis-angle or (B, k < 45) PCA coefficients."""
        k = hand_pose.shape[-1]
        pose = hand_pose if k == 45 else hand_pose @ self.components[:k]   # (B, 45)
        return pose if flat_hand_mean else pose + self.mean

    def shaped(self, betas: torch.Tensor, v_template: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 2: v_shaped = T̄ + Σ β_n S_n, and J(β) = 𝒥 v_shaped. (B, V, 3), (B, 16, 3)."""
        template = self.v_template if v_template is None else v_template
        V = len(self.v_template)
        # matmuls rather than einsum: torch's einsum costs ~20 ms a call here
        v_shaped = template + (betas @ self.shapedirs.reshape(V * 3, -1).T).reshape(-1, V, 3)   # (B, V, 3)
        return v_shaped, self.J_regressor @ v_shaped                                            # (B, 16, 3)

    def __call__(self, global_orient, hand_pose, betas=None, transl=None, flat_hand_mean: bool = True,
                 v_template=None) -> MANOOutput:
        import torch

        global_orient = torch.as_tensor(global_orient, dtype=self.dtype)
        B = global_orient.shape[0]
        hand_pose = torch.as_tensor(hand_pose, dtype=self.dtype).reshape(B, -1)
        betas = torch.zeros(B, N_BETAS, dtype=self.dtype) if betas is None else torch.as_tensor(betas, dtype=self.dtype)
        transl = torch.zeros(B, 3, dtype=self.dtype) if transl is None else torch.as_tensor(transl, dtype=self.dtype)
        template = None if v_template is None else torch.as_tensor(v_template, dtype=self.dtype)
        pose = torch.cat([global_orient.reshape(B, 3), self.full_pose(hand_pose, flat_hand_mean)], 1)  # (B, 48)
        v_shaped, J = self.shaped(betas, template)
        R = axis_angle_to_matrix(pose.reshape(B, N_JOINTS, 3))                       # (B, 16, 3, 3)
        # eq. 3: pose correctives, linear in the elements of (R_k − I) of the 15 non-root joints
        feature = (R[:, 1:] - torch.eye(3, dtype=self.dtype)).reshape(B, -1)         # (B, 135)
        V = len(self.v_template)
        v_posed = v_shaped + (feature @ self.posedirs.reshape(V * 3, -1).T).reshape(B, V, 3)
        G = self._chain(R, J)                                                        # (B, 16, 4, 4)
        # skinning transforms act on rest-pose positions: subtract each joint's rest location
        A = G.clone()
        A[..., :3, 3] = G[..., :3, 3] - (G[..., :3, :3] @ J[..., None])[..., 0]
        T = (self.weights @ A.reshape(B, N_JOINTS, 16)).reshape(B, V, 4, 4)          # (B, V, 4, 4)
        vertices = (T[..., :3, :3] @ v_posed[..., None])[..., 0] + T[..., :3, 3] + transl[:, None]
        joints = torch.cat([G[..., :3, 3] + transl[:, None], vertices[:, list(FINGERTIP_VERTICES)]], 1)
        return MANOOutput(vertices, joints[:, list(JOINT_ORDER)], J)

    def _chain(self, R: torch.Tensor, J: torch.Tensor) -> torch.Tensor:
        """World transform of each joint: G_k = G_parent(k) · [R_k | J_k − J_parent(k)]."""
        import torch

        B = R.shape[0]
        local = torch.zeros(B, N_JOINTS, 4, 4, dtype=self.dtype)
        local[..., :3, :3] = R
        local[..., 3, 3] = 1
        local[:, 0, :3, 3] = J[:, 0]
        parents = list(self.parents[1:])
        local[:, 1:, :3, 3] = J[:, 1:] - J[:, parents]
        G = [local[:, 0]]
        for k in range(1, N_JOINTS):
            G.append(G[self.parents[k]] @ local[:, k])
        return torch.stack(G, 1)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) axis-angle → (..., 3, 3); exact at zero angle."""
    import torch

    angle = aa.norm(dim=-1, keepdim=True)[..., None]                         # (..., 1, 1)
    K = torch.zeros(*aa.shape[:-1], 3, 3, dtype=aa.dtype)
    x, y, z = aa.unbind(-1)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -z, y, -x
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = z, -y, x
    # sin(θ)/θ and (1 − cos θ)/θ² of the unnormalised skew matrix, with their limits at θ = 0
    small = angle < 1e-8
    safe = torch.where(small, torch.ones_like(angle), angle)
    a = torch.where(small, torch.ones_like(angle), torch.sin(safe) / safe)
    b = torch.where(small, torch.full_like(angle, 0.5), (1 - torch.cos(safe)) / safe ** 2)
    return torch.eye(3, dtype=aa.dtype) + a * K + b * (K @ K)


def fit_shape(layer: MANOLayer, vertices) -> tuple:
    """The betas whose shaped template is closest to a personal template (778, 3), by least squares on
    the blend shapes, and the RMS residual in metres: a subject's template as ordinary MANO shape."""
    import numpy as np

    S = layer.shapedirs.double().numpy().reshape(-1, layer.shapedirs.shape[-1])          # (V·3, 10)
    offset = (np.asarray(vertices, np.float64) - layer.v_template.double().numpy()).reshape(-1)
    betas = np.linalg.lstsq(S, offset, rcond=None)[0]
    rms = float(np.sqrt(np.mean(((S @ betas - offset).reshape(-1, 3) ** 2).sum(1))))
    return betas, rms


def reframe(layer: MANOLayer, global_orient: np.ndarray, transl: np.ndarray, betas: np.ndarray,
            rot: np.ndarray, trans: np.ndarray, v_template=None) -> tuple[np.ndarray, np.ndarray]:
    """The (global_orient, transl) that put the same hand in a new frame x' = rot x + trans.

    With v = R (v_rest − J0) + J0 + t, the new hand is R' = rot R and t' = rot (J0 + t) + trans − J0:
    J0 depends on the shape, so this needs the model.
    Shapes (B, 3), (B, 3), (B, 10), (3, 3) or (B, 3, 3), (3,) or (B, 3).
    """
    import numpy as np
    import torch
    from scipy.spatial.transform import Rotation

    _, J = layer.shaped(torch.as_tensor(betas, dtype=layer.dtype),
                        None if v_template is None else torch.as_tensor(v_template, dtype=layer.dtype))
    J0 = J[:, 0].double().numpy()                                            # (B, 3)
    rot = np.broadcast_to(rot, (len(J0), 3, 3))
    new_orient = Rotation.from_matrix(rot @ Rotation.from_rotvec(global_orient).as_matrix()).as_rotvec()
    new_transl = np.einsum("bij,bj->bi", rot, J0 + transl) + trans - J0
    return new_orient, new_transl
