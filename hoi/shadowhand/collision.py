"""The MJCF's collision primitives with analytic, batched, differentiable signed distances (torch).

Primitives: capsules (radius, half length along the geom z axis), boxes (half extents) and the
forearm's convex mesh, stored as bounding planes of its hull. They are kept grouped by kind (capsules,
then boxes, then convex hulls) so each formula runs only on its own kind. Signed distance is exact for
capsules and boxes; for the convex mesh it is the max over planes of the plane distance: exact inside
and where the nearest feature is a face, too small (a lower bound) near edges and corners outside, on
a polytope within 1 mm of the hull (see `_hull_planes`).
"""
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from hoi.shadowhand.mjcf import HandSpec
from hoi.shadowhand.rotations import quat_to_matrix

KINDS = ("capsule", "box", "mesh")  # MJCF geom types, in storage order
CAPSULE, BOX, CONVEX = 0, 1, 2  # codes in `Primitives.kind`
PLANE_MERGE_DEG = 5.0


@dataclass(frozen=True)
class Primitives:
    names: tuple[str, ...]  # MJCF geom names, capsules first, then boxes, then meshes
    n_capsule: int
    n_box: int
    link: torch.Tensor  # (K,) long
    rot: torch.Tensor  # (K, 3, 3) geom frame in the link frame
    pos: torch.Tensor  # (K, 3)
    size: torch.Tensor  # (K, 3) capsule (radius, half length, 0); box half extents; mesh unused
    planes: torch.Tensor  # (C, F, 4) per hull: unit normals n and offsets d (inside: n.x <= d) in the
    #                       geom frame; a hull with fewer than F planes is padded with n = 0, d = 1
    reach: torch.Tensor  # (K,) radius of a ball about the geom origin that contains the primitive

    @property
    def kind(self) -> torch.Tensor:
        """(K,) long: CAPSULE, BOX or CONVEX."""
        return torch.tensor([KINDS.index(k) for k in self.kinds], device=self.link.device)

    @property
    def kinds(self) -> tuple[str, ...]:
        n_mesh = len(self.names) - self.n_capsule - self.n_box
        return ("capsule",) * self.n_capsule + ("box",) * self.n_box + ("mesh",) * n_mesh

    @property
    def solid_index(self) -> list[int]:
        """Indices of the capsules and boxes: every primitive but the mesh hulls (the forearm's)."""
        return list(range(self.n_capsule + self.n_box))

    def solids(self) -> "Primitives":
        """The capsules and boxes alone (`solid_index`)."""
        return self.select(self.solid_index)

    @staticmethod
    def from_spec(spec: HandSpec) -> "Primitives":
        geoms = sorted(spec.collisions, key=lambda c: KINDS.index(c.kind))
        hulls = [_hull_planes(c.vertices) for c in geoms if c.kind == "mesh"]
        planes = np.tile([0.0, 0.0, 0.0, 1.0], (len(hulls), max([len(h) for h in hulls], default=0), 1))
        for k, h in enumerate(hulls):
            planes[k, : len(h)] = h
        f64 = dict(dtype=torch.float64)
        return Primitives(
            names=tuple(c.name for c in geoms),
            n_capsule=sum(c.kind == "capsule" for c in geoms), n_box=sum(c.kind == "box" for c in geoms),
            link=torch.tensor([c.link for c in geoms]),
            rot=quat_to_matrix(torch.tensor(np.stack([c.quat for c in geoms]), **f64)),
            pos=torch.tensor(np.stack([c.pos for c in geoms]), **f64),
            size=torch.tensor(np.stack([c.size for c in geoms]), **f64),
            planes=torch.tensor(planes, **f64),
            reach=torch.tensor([_reach(c) for c in geoms], **f64))

    def select(self, index: list[int]) -> "Primitives":
        """The primitives at `index` (repeats allowed), which must keep the kinds grouped."""
        kinds = [self.kinds[i] for i in index]
        if kinds != sorted(kinds, key=KINDS.index):
            raise ValueError("selected primitives must stay grouped: capsules, boxes, meshes")
        hull = [i - self.n_capsule - self.n_box for i, k in zip(index, kinds) if k == "mesh"]
        idx = torch.tensor(index, dtype=torch.long)
        return Primitives(tuple(self.names[i] for i in index), kinds.count("capsule"), kinds.count("box"),
                          self.link[idx], self.rot[idx], self.pos[idx], self.size[idx],
                          self.planes[torch.tensor(hull, dtype=torch.long)], self.reach[idx])


def _reach(geom) -> float:
    """Radius of a ball about the geom origin containing it (hulls: + the plane polytope's 1 mm excess)."""
    if geom.kind == "capsule":
        return float(geom.size[0] + geom.size[1])
    if geom.kind == "box":
        return float(np.linalg.norm(geom.size))
    return float(np.linalg.norm(geom.vertices, axis=1).max()) + 0.002


def _hull_planes(vertices: np.ndarray) -> np.ndarray:
    """(V, 3) -> (F, 4) bounding planes of the convex hull, with normals merged within PLANE_MERGE_DEG.

    The forearm hull has 906 near-coplanar triangles; one plane per triangle would make the SDF cost
    900 dot products per query. Keeping one normal per 5-degree cone (largest faces first) and pushing
    each plane out to the farthest hull vertex gives ~190 planes bounding a polytope that contains the
    hull and exceeds it by < 1 mm (measured on the forearm: 0.9 mm).
    """
    hull = trimesh.convex.convex_hull(vertices)
    cos_tol, kept = np.cos(np.radians(PLANE_MERGE_DEG)), []
    for face in np.argsort(-hull.area_faces, kind="stable"):
        if not kept or (hull.face_normals[kept] @ hull.face_normals[face]).max() < cos_tol:
            kept.append(face)
    normals = hull.face_normals[kept]
    return np.concatenate([normals, (hull.vertices @ normals.T).max(0)[:, None]], axis=1)


def primitive_poses(prims: Primitives, link_poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """link_poses (B, L, 4, 4) -> primitive world rotations (B, K, 3, 3) and positions (B, K, 3)."""
    link_rot, link_pos = link_poses[:, prims.link, :3, :3], link_poses[:, prims.link, :3, 3]
    return link_rot @ prims.rot, torch.einsum("bkij,kj->bki", link_rot, prims.pos) + link_pos


def to_local(points: torch.Tensor, rot: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """World points (B, N, 3) into K frames (B, K, 3, 3), (B, K, 3) -> (B, N, K, 3): R^T (x - t)."""
    return torch.einsum("bnj,bkji->bnki", points, rot) - torch.einsum("bkj,bkji->bki", pos, rot)[:, None]


def local_sdf(prims: Primitives, x: torch.Tensor) -> torch.Tensor:
    """Points in each primitive's own frame x (..., K, 3) -> signed distances (..., K)."""
    nc, nb = prims.n_capsule, prims.n_box
    cap, box, hull = x[..., :nc, :], x[..., nc:nc + nb, :], x[..., nc + nb:, :]
    radius, half = prims.size[:nc, 0], prims.size[:nc, 1]
    dz = cap[..., 2] - torch.minimum(torch.maximum(cap[..., 2], -half), half)  # beyond the segment
    d_cap = torch.linalg.vector_norm(torch.cat([cap[..., :2], dz[..., None]], -1), dim=-1) - radius
    q = box.abs() - prims.size[nc:nc + nb]
    d_box = torch.linalg.vector_norm(q.clamp(min=0), dim=-1) + q.amax(-1).clamp(max=0)
    d_hull = (torch.einsum("...cj,cfj->...cf", hull, prims.planes[..., :3]) - prims.planes[..., 3]).amax(-1) \
        if prims.planes.shape[0] else hull[..., 0]
    return torch.cat([d_cap, d_box, d_hull], dim=-1)


def primitive_distances(prims: Primitives, link_poses: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Query points (B, N, 3) -> signed distance to every primitive (B, N, K); negative inside.

    Capsules are measured in the world frame from dot products (no (B, N, K, 3) frame change, the
    bulk of the cost: the hand has 16 capsules and 3 boxes), the rest in their own frames."""
    rot, pos = primitive_poses(prims, link_poses)
    nc = prims.n_capsule
    d_cap = _capsule_distances(points, rot[:, :nc, :, 2], pos[:, :nc], prims.size[:nc, 0], prims.size[:nc, 1])
    if nc == len(prims.names):
        return d_cap
    rest = prims.select(list(range(nc, len(prims.names))))
    return torch.cat([d_cap, local_sdf(rest, to_local(points, rot[:, nc:], pos[:, nc:]))], dim=-1)


def _capsule_distances(x: torch.Tensor, axis: torch.Tensor, centre: torch.Tensor, radius: torch.Tensor,
                       half: torch.Tensor) -> torch.Tensor:
    """Points x (B, N, 3), capsules with unit axes (B, C, 3), centres (B, C, 3), radii and half
    lengths (C,) -> (B, N, C): with s = (x − c)·u the coordinate along the axis,
    d² = |x − c|² − s² + (s − clamp(s, −h, h))² is the squared distance to the segment."""
    d2 = torch.baddbmm((centre * centre).sum(-1)[:, None], x, centre.transpose(1, 2), alpha=-2)   # (B, N, C)
    d2 += (x * x).sum(-1)[..., None]                                                               # |x − c|²
    s = torch.baddbmm(-(centre * axis).sum(-1)[:, None], x, axis.transpose(1, 2))                 # (B, N, C)
    beyond = s - s.clamp(min=-half, max=half)
    d2.addcmul_(s, s, value=-1).addcmul_(beyond, beyond)
    return d2.clamp_(min=1e-12).sqrt_() - radius
