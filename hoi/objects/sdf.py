"""Signed distance to an object mesh: exact (open3d ray casting) and a voxel grid queried in torch.

Negative inside. The sign comes from ray parity, so the mesh must be one watertight surface (which
`hoi.objects.generate` guarantees).
"""
import math

import numpy as np
import open3d as o3d
import torch
import torch.nn.functional as F
import trimesh


class ExactSDF:
    """Exact queries against a mesh by open3d ray casting (for evaluation and grid building)."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (float32, shape points.shape[:-1]); negative inside."""
        return self.scene.compute_signed_distance(_tensor(points)).numpy()

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Exact inside test (bool, shape points.shape[:-1]); three rays vote against edge hits."""
        return self.scene.compute_occupancy(_tensor(points), nsamples=3).numpy().astype(bool)

    def closest_faces(self, points: np.ndarray) -> np.ndarray:
        """Index of the mesh face nearest each point (int64, shape points.shape[:-1])."""
        return self.scene.compute_closest_points(_tensor(points))["primitive_ids"].numpy().astype(np.int64)


def _tensor(points: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))


class ObjectSDF(ExactSDF):
    """A signed-distance grid of pitch `pitch` covering the mesh's bounds plus `margin`.

    Calling it on torch points (..., 3) gives (...) signed distances by trilinear interpolation,
    differentiable w.r.t. the points. Outside the grid the distance to the grid box is added to the
    border value, so gradients still point back toward the object.

    Only cells near the surface are exact: the grid is first built COARSEN times coarser, and a fine
    cell is queried exactly where that coarse grid says it is within BAND_M of the surface; elsewhere
    it keeps the coarse value. A signed distance is 1-Lipschitz, so the coarse value is off by at
    most COARSEN·pitch·√3/2 (8.7 mm here): every cell truly within BAND_M − 8.7 mm = 11 mm of the
    surface is exact, and far cells keep the right sign (their coarse value exceeds its error).
    """
    COARSEN = 4
    BAND_M = 0.02

    def __init__(self, mesh: trimesh.Trimesh, pitch: float = 0.0025, margin: float = 0.03):
        super().__init__(mesh)
        lo = np.asarray(mesh.bounds[0], dtype=np.float64) - margin
        shape = np.ceil((mesh.bounds[1] + margin - lo) / pitch).astype(int) + 1  # (nx, ny, nz)
        self.pitch, self.shape = float(pitch), tuple(int(s) for s in shape)
        self.lo = lo
        self.hi = lo + (shape - 1) * pitch
        # (nz, ny, nx): grid_sample reads the last axis as x.
        self.values = torch.from_numpy(self._banded_values(shape))[None, None]
        self._cache: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def _nodes(self, zyx: np.ndarray, pitch: float) -> np.ndarray:
        """(..., 3) positions of grid nodes given by (z, y, x) indices (..., 3) at `pitch` from self.lo."""
        return self.lo + pitch * zyx[..., ::-1]

    def _banded_values(self, shape: np.ndarray) -> np.ndarray:
        """(nz, ny, nx) float32 grid values: exact within BAND_M of the surface, coarse elsewhere."""
        from scipy.ndimage import map_coordinates

        coarse_shape = -(-(shape - 1) // self.COARSEN) + 1
        coarse_nodes = np.moveaxis(np.indices(tuple(coarse_shape[::-1])), 0, -1)      # (cz, cy, cx, 3)
        coarse = self.signed_distance(self._nodes(coarse_nodes, self.COARSEN * self.pitch))
        fine = np.indices(tuple(shape[::-1])).reshape(3, -1) / self.COARSEN            # in coarse cells
        values = map_coordinates(coarse, fine, order=1).reshape(tuple(shape[::-1])).astype(np.float32)
        near = np.abs(values) < self.BAND_M
        values[near] = self.signed_distance(self._nodes(np.argwhere(near), self.pitch))
        return values

    def _on(self, like: torch.Tensor):
        key = (like.device, like.dtype)
        if key not in self._cache:
            self._cache[key] = (self.values.to(device=like.device, dtype=like.dtype),
                                torch.as_tensor(self.lo, device=like.device, dtype=like.dtype),
                                torch.as_tensor(self.hi, device=like.device, dtype=like.dtype))
        return self._cache[key]

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        if points.shape[-1] != 3:
            raise ValueError(f"ObjectSDF expects points (..., 3), got {tuple(points.shape)}")
        values, lo, hi = self._on(points)
        flat = points.reshape(-1, 3)
        inside = torch.maximum(torch.minimum(flat, hi), lo)
        beyond = torch.linalg.vector_norm(flat - inside, dim=-1)
        coords = (2 * (inside - lo) / (hi - lo) - 1).view(1, -1, 1, 1, 3)
        sampled = F.grid_sample(values, coords, mode="bilinear", padding_mode="border", align_corners=True)
        return (sampled.view(-1) + beyond).view(points.shape[:-1])

    @property
    def num_cells(self) -> int:
        return math.prod(self.shape)
