"""Hand self-penetration energy: spheres along each capsule tested against other primitives' SDFs.

A capsule is the union of spheres of its radius along its axis, so sphere depth inside another
primitive measures their overlap; every pair that is checked has a capsule side (the hand has no two
boxes that can meet) and each overlap is counted once. Pairs checked: primitives on different links
that are not adjacent once links without geometry (knuckles, thumb base and hub) are skipped, minus
link pairs that overlap at zero joint angles, and only from the palm outwards: the wrist and forearm
sit below the palm, and no finger comes within 3.5 cm of them inside the joint limits (measured on
20000 random and extreme configurations). What is left is what the hand really can hit: fingers
against each other, the palm and the thumb.
"""
import dataclasses
import math
from dataclasses import dataclass

import torch

from hoi.shadowhand import kinematics
from hoi.shadowhand.collision import Primitives, local_sdf, primitive_poses, to_local

EXCLUDED_LINKS = ("forearm", "wrist")


@dataclass(frozen=True)
class SelfCollision:
    centers: torch.Tensor  # (S, 3) sphere centres in their link frames
    radius: torch.Tensor  # (S,)
    link: torch.Tensor  # (S,) long
    sphere: torch.Tensor  # (M,) long: sphere of each checked (sphere, primitive) pair
    target: torch.Tensor  # (M,) long: its primitive, an index into the hand's `Primitives`
    targets: Primitives  # (M,) those primitives (their sizes, kind-grouped: pairs are sorted by kind)
    link_pairs: tuple[tuple[int, int], ...]  # (a, b), a < b: link pairs that can collide


def capsule_spheres(prims: Primitives) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Spheres covering the capsules, spaced at most half a radius apart (the union deviates from the
    capsule surface by < 3.2% of the radius) -> centres (S, 3) in link frames, radii (S,), capsule (S,)."""
    centers, radii, owner = [], [], []
    for k in range(prims.n_capsule):
        r, h = prims.size[k, 0], prims.size[k, 1]
        z = torch.linspace(-h, h, math.ceil(4 * h / r) + 1, dtype=prims.size.dtype)
        local = torch.stack([torch.zeros_like(z), torch.zeros_like(z), z], -1)
        centers.append(local @ prims.rot[k].T + prims.pos[k])
        radii.append(torch.full((len(z),), float(r), dtype=r.dtype))
        owner.append(torch.full((len(z),), k))
    return torch.cat(centers), torch.cat(radii), torch.cat(owner)


def build(prims: Primitives, tree: kinematics.KinematicTree, link_names: tuple[str, ...]) -> SelfCollision:
    centers, radius, owner = capsule_spheres(prims)

    def link_pair(i: int, k: int) -> tuple[int, int]:
        return tuple(sorted((int(prims.link[i]), int(prims.link[k]))))

    with_geometry = {int(link) for link in prims.link if link_names[link] not in EXCLUDED_LINKS}
    geom_parent = {}
    for link in with_geometry:
        p = int(tree.parent[link])
        while p >= 0 and p not in with_geometry:
            p = int(tree.parent[p])
        geom_parent[link] = p
    candidate = {(a, b) for a in with_geometry for b in with_geometry
                 if a < b and geom_parent[a] != b and geom_parent[b] != a}
    non_capsules = range(prims.n_capsule, len(prims.names))
    if any(link_pair(a, b) in candidate for a in non_capsules for b in non_capsules if a < b):
        raise ValueError("two non-capsule primitives can collide; sphere covers exist only for capsules")

    # (capsule i, primitive k > i): each unordered pair once, with a capsule on the sphere side.
    pairs = [(i, k) for i in range(prims.n_capsule) for k in range(i + 1, len(prims.names))
             if link_pair(i, k) in candidate]
    zero = torch.zeros(1, tree.axis.shape[0], dtype=centers.dtype)
    rest = kinematics.forward(tree, zero[:, :3], torch.eye(3, dtype=zero.dtype)[None], zero)
    overlapping = {link_pair(i, k) for i, k in pairs if _depths(
        _cover(prims, centers, radius, owner, [(i, k)]), prims, rest).gt(0).any()}
    pairs = sorted((ik for ik in pairs if link_pair(*ik) not in overlapping), key=lambda ik: ik[1])
    return dataclasses.replace(_cover(prims, centers, radius, owner, pairs),
                               link_pairs=tuple(sorted(candidate - overlapping)))


def _cover(prims, centers, radius, owner, pairs) -> SelfCollision:
    """The (sphere, primitive) pairs for primitive pairs (capsule i, k), sorted by k's kind."""
    sphere = [int(s) for i, _ in pairs for s in (owner == i).nonzero()[:, 0]]
    target = [k for i, k in pairs for _ in range(int((owner == i).sum()))]
    return SelfCollision(centers, radius, prims.link[owner], torch.tensor(sphere, dtype=torch.long),
                         torch.tensor(target, dtype=torch.long), prims.select(target), ())


def _depths(sc: SelfCollision, prims: Primitives, link_poses: torch.Tensor) -> torch.Tensor:
    """Depth (B, M) of each checked sphere inside its primitive, for link poses (B, L, 4, 4)."""
    rot, pos = link_poses[:, sc.link, :3, :3], link_poses[:, sc.link, :3, 3]
    world = torch.einsum("bsij,sj->bsi", rot, sc.centers) + pos  # (B, S, 3)
    # All spheres into all primitive frames is one batched matmul; cheaper than per-pair gathers.
    local = to_local(world, *primitive_poses(prims, link_poses))  # (B, S, K, 3)
    local = local.flatten(1, 2)[:, sc.sphere * len(prims.names) + sc.target]  # (B, M, 3)
    return (sc.radius[sc.sphere] - local_sdf(sc.targets, local)).clamp(min=0)


def penetration_energy(sc: SelfCollision, prims: Primitives, link_poses: torch.Tensor) -> torch.Tensor:
    """link_poses (B, L, 4, 4) -> (B,) summed sphere depths (m) over the checked pairs; 0 when free."""
    return _depths(sc, prims, link_poses).sum(-1)
