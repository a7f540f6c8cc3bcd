"""Batched, differentiable rotation helpers (torch). Matrices rotate column vectors: x_world = R @ x."""
import torch


def rot6d_to_matrix(r6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3). The 6D representation (Zhou et al. 2019) is the first two columns of R,
    concatenated; Gram-Schmidt makes any non-degenerate input a rotation."""
    a, b = r6[..., :3], r6[..., 3:]
    x = torch.nn.functional.normalize(a, dim=-1)
    y = torch.nn.functional.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def matrix_to_rot6d(rot: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6), the inverse of `rot6d_to_matrix` on rotations."""
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector (axis * angle, radians) -> (..., 3, 3), Rodrigues' formula.
    Smooth at zero angle: sin(t)/t and (1-cos t)/t^2 switch to their Taylor series there."""
    t2 = (aa * aa).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = t2 < 1e-8
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    a = torch.where(small, 1 - t2 / 6, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24, (1 - torch.cos(t)) / t2_safe)
    k = skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def axis_angle_rotations(axes: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Rotations about fixed unit axes: axes (J, 3), angles (B, J) -> (B, J, 3, 3)."""
    k = skew(axes)  # (J, 3, 3)
    s, c = torch.sin(angles)[..., None, None], torch.cos(angles)[..., None, None]
    return torch.eye(3, dtype=axes.dtype, device=axes.device) + s * k + (1 - c) * (k @ k)


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with skew(v) @ x = cross(v, x)."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), any norm -> (..., 3, 3)."""
    w, x, y, z = torch.nn.functional.normalize(q, dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], dim=-1).reshape(*q.shape[:-1], 3, 3)


def make_pose(rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """rot (..., 3, 3), trans (..., 3) -> homogeneous (..., 4, 4)."""
    top = torch.cat([rot, trans[..., None]], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) rigid transform -> its inverse."""
    rot_t = pose[..., :3, :3].transpose(-1, -2)
    return make_pose(rot_t, -(rot_t @ pose[..., :3, 3:])[..., 0])
