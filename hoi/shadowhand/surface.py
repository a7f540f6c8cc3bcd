"""A fixed, seeded sample of points on the hand's link meshes, in link frames (numpy, once at load).

Points are spread over links in proportion to mesh area (largest-remainder rounding), then drawn
area-weighted on each link's triangles; the same (count, seed) always gives the same points in the
same order (sorted by link). The forearm is left out: its mesh has 3x the area of the whole hand and it
is never part of a grasp. Normals are the STL face normals, which point outwards (consistent winding).
"""
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from hoi.shadowhand.mjcf import HandSpec, Visual
from hoi.shadowhand.rotations import quat_to_matrix

EXCLUDED_LINKS = ("forearm",)
# Palm side of each link, in its frame: the fingers curl towards -y of the palm, the thumb pad faces
# -x of the thumb links (where the MJCF puts the thumb's touch sensor).
PAD_DIRECTIONS = {"palm": (0, -1, 0)} | {
    f"{f}{p}": (0, -1, 0) for f in ("ff", "mf", "rf", "lf") for p in ("proximal", "middle", "distal")} | {
    f"th{p}": (-1, 0, 0) for p in ("proximal", "middle", "distal")}
PAD_COS = 0.5  # a point is on the pad if its normal is within 60 degrees of the pad direction


@dataclass(frozen=True)
class SurfaceSample:
    points: torch.Tensor  # (P, 3) in the link frame
    normals: torch.Tensor  # (P, 3) unit, in the link frame
    link: torch.Tensor  # (P,) long
    contact: torch.Tensor  # (P,) bool: on the palm side of the palm, phalanges and thumb
    segments: tuple[tuple[int, int, int], ...]  # (link, start, stop): points[start:stop] are on link

    def transform(self, link_poses: torch.Tensor, normals: bool = False) -> torch.Tensor:
        """Link poses (B, L, 4, 4) -> world points (or normals) (B, P, 3). One small matmul per link:
        much faster, forward and backward, than gathering a pose per point."""
        local = self.normals if normals else self.points
        out = []
        for link, start, stop in self.segments:
            rot = link_poses[:, link, :3, :3]  # (B, 3, 3)
            x = local[start:stop] @ rot.transpose(-1, -2)  # (B, n, 3)
            out.append(x if normals else x + link_poses[:, link, None, :3, 3])
        return torch.cat(out, dim=1)


def link_meshes(spec: HandSpec) -> dict[int, trimesh.Trimesh]:
    """Each link's visual meshes, merged, in the link frame (metres)."""
    parts: dict[int, list[trimesh.Trimesh]] = {}
    for visual in spec.visuals:
        if spec.links[visual.link].name not in EXCLUDED_LINKS:
            parts.setdefault(visual.link, []).append(_placed_mesh(visual))
    return {link: trimesh.util.concatenate(meshes) for link, meshes in sorted(parts.items())}


def _placed_mesh(visual: Visual) -> trimesh.Trimesh:
    mesh = trimesh.load(visual.file, force="mesh", process=False)
    transform = np.eye(4)
    transform[:3, :3] = quat_to_matrix(torch.tensor(visual.quat)).numpy() * visual.scale
    transform[:3, 3] = visual.pos
    return mesh.apply_transform(transform)


def sample_surface(spec: HandSpec, count: int, seed: int = 0) -> SurfaceSample:
    if count < 1:
        raise ValueError(f"need at least one surface point, got {count}")
    meshes = link_meshes(spec)
    links = list(meshes)
    areas = np.array([meshes[link].area for link in links])
    share = count * areas / areas.sum()
    per_link = np.floor(share).astype(int)
    per_link[np.argsort(per_link - share, kind="stable")[: count - per_link.sum()]] += 1

    rng = np.random.default_rng(seed)
    points, normals, owner = [], [], []
    for link, n in zip(links, per_link):
        mesh = meshes[link]
        faces = rng.choice(len(mesh.faces), size=n, p=mesh.area_faces / mesh.area)
        u, v = rng.random((2, n))
        flip = u + v > 1  # fold the unit square onto the triangle: uniform barycentrics
        u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
        tri = mesh.triangles[faces]  # (n, 3, 3)
        points.append(tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0]))
        normals.append(mesh.face_normals[faces])
        owner.append(np.full(n, link))
    points, normals, owner = np.concatenate(points), np.concatenate(normals), np.concatenate(owner)

    pad = np.zeros_like(normals)
    for link in set(owner.tolist()):
        pad[owner == link] = PAD_DIRECTIONS.get(spec.links[link].name, (0, 0, 0))
    contact = (normals * pad).sum(-1) > PAD_COS
    stops = np.cumsum(per_link)
    segments = tuple((int(link), int(end - n), int(end)) for link, n, end in zip(links, per_link, stops) if n)
    return SurfaceSample(torch.tensor(points), torch.tensor(normals), torch.tensor(owner),
                         torch.tensor(contact), segments)
