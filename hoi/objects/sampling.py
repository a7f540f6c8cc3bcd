"""Area-weighted surface samples with per-point part and affordance labels."""
import numpy as np

from .instance import ObjectInstance


def sample_surface(instance: ObjectInstance, n: int, rng: np.random.Generator):
    """`n` points uniform over the surface area: (points (n,3) float32, outward normals (n,3) float32,
    part index (n,) int16). The same rng state gives the same samples."""
    mesh = instance.mesh
    cdf = np.cumsum(mesh.area_faces)
    face = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    face = np.minimum(face, len(cdf) - 1)  # guards the r * cdf[-1] == cdf[-1] rounding case
    u, v = rng.random((2, n))
    fold = u + v > 1
    u[fold], v[fold] = 1 - u[fold], 1 - v[fold]
    tri = mesh.triangles[face]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    normals = mesh.face_normals[face]
    return points.astype(np.float32), normals.astype(np.float32), instance.face_part[face].astype(np.int16)


def point_affordance(instance: ObjectInstance, part_index: np.ndarray) -> np.ndarray:
    """(n,) int16 AffordPose-style per-point label: the primary affordance of each point's part
    (0 = Null for parts that afford nothing)."""
    return instance.part_primary[np.asarray(part_index)]


def point_affordance_multihot(instance: ObjectInstance, part_index: np.ndarray) -> np.ndarray:
    """(n, NUM_CLASSES) bool: every affordance of each point's part."""
    return instance.part_affordances[np.asarray(part_index)]
