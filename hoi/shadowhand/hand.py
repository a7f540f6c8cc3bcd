"""`ShadowHand`: joints, limits, coupling, torch kinematics, surface points and collision geometry.

All batched methods take and return torch tensors with the batch first; poses are (B, 4, 4) rigid
transforms with x_world = pose @ x_link. Link poses come from `forward_kinematics`, once per step, and
feed the other methods. Root frame: the palm (see `kinematics.py`).
"""
import functools
from dataclasses import dataclass
from pathlib import Path

import torch

from hoi.shadowhand import _tensors, collision, kinematics, self_collision, surface
from hoi.shadowhand.mjcf import HandSpec, load_spec
from hoi.shadowhand.urdf import urdf_path

FINGERS = (("thumb", "th"), ("index", "ff"), ("middle", "mf"), ("ring", "rf"), ("little", "lf"))
# 21 keypoints: the wrist, then per finger three joint centres from proximal to distal and the tip.
KEYPOINT_NAMES = ("wrist",) + tuple(
    f"{finger}_{part}" for finger, _ in FINGERS
    for part in (("cmc", "mcp", "ip", "tip") if finger == "thumb" else ("mcp", "pip", "dip", "tip")))
# Where each keypoint is: the origin of a link (on its joint axes) or a site. The wrist is the palm
# origin, on the WRJ0 axis: it is the root translation. Thumb: base (THJ4/3), hub (THJ2/1), distal
# (THJ0); fingers: knuckle (J3/J2), middle (J1), distal (J0); tips: the MJCF's S_*tip sites.
_KEYPOINT_SOURCES = ("palm",) + tuple(
    src for _, p in FINGERS
    for src in ((f"{p}base", f"{p}hub", f"{p}distal") if p == "th" else (f"{p}knuckle", f"{p}middle", f"{p}distal"))
    + (f"S_{p}tip",))


@dataclass(frozen=True)
class ShadowHand:
    joint_names: tuple[str, ...]  # 24, MJCF order: WRJ1, WRJ0, FFJ3..FFJ0, MF, RF, LFJ4..LFJ0, THJ4..THJ0
    link_names: tuple[str, ...]  # 25, MJCF body order, forearm (the URDF / PyBullet base) first
    lower: torch.Tensor  # (J,) joint limits, radians
    upper: torch.Tensor  # (J,)
    coupled: tuple[tuple[int, int], ...]  # (distal J0, middle J1) joint index pairs tied by a tendon
    coupling_coef: torch.Tensor  # (C, 2) tendon coefficients (distal, middle), metres per radian
    coupling_range: torch.Tensor  # (C, 2) allowed tendon length (lower, upper), metres
    urdf_path: Path
    tree: kinematics.KinematicTree
    keypoint_link: torch.Tensor  # (21,) long
    keypoint_offset: torch.Tensor  # (21, 3) in the link frame
    surface: surface.SurfaceSample
    primitives: collision.Primitives
    self_collision: self_collision.SelfCollision

    @classmethod
    def load(cls, n_surface_points: int = 1000, seed: int = 0, device="cpu",
             dtype: torch.dtype = torch.float32) -> "ShadowHand":
        """Build (or reuse) the hand; the URDF lives in the graspline cache (`hoi.cache`)."""
        return _load(n_surface_points, seed).to(device, dtype)

    def to(self, device=None, dtype=None) -> "ShadowHand":
        return _tensors.to(self, device, dtype)

    # --- kinematics --------------------------------------------------------------------------------
    def forward_kinematics(self, root_trans: torch.Tensor, root_rot: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Palm pose: root_trans (B, 3), root_rot (B, 3, 3); joint angles q (B, 24) -> link world
        poses (B, L, 4, 4). Link 0 (forearm) is the pose to give the PyBullet base (`BulletHand` does)."""
        return kinematics.forward(self.tree, root_trans, root_rot, q)

    def base_pose(self, root_trans: torch.Tensor, root_rot: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) forearm link pose (the URDF base) that puts the palm at (root_trans, root_rot)."""
        return self.forward_kinematics(root_trans, root_rot, q)[:, 0]

    def keypoints(self, link_poses: torch.Tensor) -> torch.Tensor:
        """(B, L, 4, 4) -> (B, 21, 3) in `KEYPOINT_NAMES` order."""
        return _transform(link_poses, self.keypoint_link, self.keypoint_offset)

    def surface_points(self, link_poses: torch.Tensor) -> torch.Tensor:
        """(B, L, 4, 4) -> (B, P, 3): the fixed surface sample, same order every call."""
        return self.surface.transform(link_poses)

    def surface_normals(self, link_poses: torch.Tensor) -> torch.Tensor:
        """(B, L, 4, 4) -> (B, P, 3) outward unit normals of `surface_points`."""
        return self.surface.transform(link_poses, normals=True)

    @property
    def contact_indices(self) -> torch.Tensor:
        """(P_c,) indices of surface points on the palm side of the palm, phalanges and thumb."""
        return self.surface.contact.nonzero()[:, 0]

    # --- joints ------------------------------------------------------------------------------------
    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """(B, 24) -> (B, 24) inside the joint limits."""
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def sample_joints(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(batch, 24) uniform within the limits, then `couple`d: valid configurations."""
        u = torch.rand(batch, len(self.joint_names), generator=generator, dtype=self.lower.dtype)
        return self.couple(self.lower + (self.upper - self.lower) * u.to(self.lower.device))

    def couple(self, q: torch.Tensor) -> torch.Tensor:
        """(B, 24) -> (B, 24) obeying the J1/J0 tendons of the index, middle, ring and little fingers.

        The MJCF ties distal J0 to middle J1 with fixed tendon T_xxJ1c, whose length
        0.00705 q_J0 - 0.00805 q_J1 must stay within +-0.001 m (coefficients read from the MJCF; they
        are the two phalanges' capsule radii: one tendon over both joints, as in the real hand, where J0
        has no actuator of its own and follows J1). Here the tendon sits at the band's centre, length 0:
        q_J0 = (0.00805 / 0.00705) q_J1 = 1.1418 q_J1, exactly what the PyBullet gear imposes
        (`bullet.py`), so a configuration means the same in both. J1 is first clamped to where that
        keeps J0 inside its limits: q_J1 <= 1.571 / 1.1418 = 1.376 rad. Other joints are clamped to
        their limits. Differentiable (almost everywhere); a projection: couple(couple(q)) == couple(q).
        """
        q = self.clamp(q)
        distal, middle = self._coupled_index()
        c0, c1 = self.coupling_coef[:, 0], self.coupling_coef[:, 1]
        centre = self.coupling_range.mean(1)
        ends = (centre - c0 * self.lower[distal]) / c1, (centre - c0 * self.upper[distal]) / c1
        q1_lo = torch.maximum(torch.minimum(*ends), self.lower[middle])
        q1_hi = torch.minimum(torch.maximum(*ends), self.upper[middle])
        q1 = torch.minimum(torch.maximum(q[:, middle], q1_lo), q1_hi)
        q0 = torch.minimum(torch.maximum((centre - c1 * q1) / c0, self.lower[distal]), self.upper[distal])
        return q.index_copy(1, middle, q1).index_copy(1, distal, q0)

    def tendon_lengths(self, q: torch.Tensor) -> torch.Tensor:
        """(B, 24) -> (B, C) coupling tendon lengths in metres; obeyed when inside `coupling_range`."""
        distal, middle = self._coupled_index()
        return self.coupling_coef[:, 0] * q[:, distal] + self.coupling_coef[:, 1] * q[:, middle]

    @property
    def reduced_joint_names(self) -> tuple[str, ...]:
        """The 20 independent joints: all but the coupled distal J0s."""
        return tuple(n for i, n in enumerate(self.joint_names) if i not in {d for d, _ in self.coupled})

    def reduce(self, q: torch.Tensor) -> torch.Tensor:
        """(B, 24) -> (B, 20) in `reduced_joint_names` order."""
        return q[:, self._free_index()]

    def expand(self, q_reduced: torch.Tensor) -> torch.Tensor:
        """(B, 20) -> (B, 24) `couple`d: the coupled J0s are derived from their J1s."""
        q = q_reduced.new_zeros(q_reduced.shape[0], len(self.joint_names))
        return self.couple(q.index_copy(1, self._free_index(), q_reduced))

    def _coupled_index(self) -> tuple[torch.Tensor, torch.Tensor]:
        pairs = torch.tensor(self.coupled, device=self.lower.device)
        return pairs[:, 0], pairs[:, 1]

    def _free_index(self) -> torch.Tensor:
        distal = {d for d, _ in self.coupled}
        return torch.tensor([i for i in range(len(self.joint_names)) if i not in distal], device=self.lower.device)

    # --- collision geometry ------------------------------------------------------------------------
    def signed_distance(self, points: torch.Tensor, link_poses: torch.Tensor, forearm: bool = True) -> torch.Tensor:
        """Query points (B, N, 3) -> (B, N) signed distance to the nearest collision primitive, negative
        inside; `forearm=False` skips the forearm hull (cheaper, for points near the fingers)."""
        prims = self.primitives if forearm else self.primitives.solids()
        return collision.primitive_distances(prims, link_poses, points).amin(-1)

    def inside(self, points: torch.Tensor, link_poses: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) -> (B, N) bool: inside any collision primitive. Only points within some
        primitive's bounding ball are tested exactly (for a voxelised object, a small share)."""
        _, centre = collision.primitive_poses(self.primitives, link_poses)             # (B, K, 3)
        near = (torch.cdist(points.to(centre.dtype), centre) < self.primitives.reach).any(-1)  # (B, N)
        out = torch.zeros(points.shape[:2], dtype=torch.bool, device=points.device)
        for b in range(len(points)):
            idx = torch.nonzero(near[b])[:, 0]
            if len(idx):
                out[b, idx] = self.signed_distance(points[b:b + 1, idx], link_poses[b:b + 1])[0] < 0
        return out

    def self_penetration(self, link_poses: torch.Tensor) -> torch.Tensor:
        """(B, L, 4, 4) -> (B,) self-penetration energy in metres (see `self_collision.py`); 0 if free."""
        return self_collision.penetration_energy(self.self_collision, self.primitives, link_poses)


def _transform(link_poses: torch.Tensor, link: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Points `local` (P, 3) fixed in links `link` (P,) -> world (B, P, 3)."""
    pose = link_poses[:, link]  # (B, P, 4, 4)
    return torch.einsum("bpij,pj->bpi", pose[..., :3, :3], local) + pose[..., :3, 3]


@functools.lru_cache(maxsize=4)
def _load(n_surface_points: int, seed: int) -> ShadowHand:
    spec = load_spec()
    tree = kinematics.KinematicTree.from_spec(spec)
    prims = collision.Primitives.from_spec(spec)
    f64 = dict(dtype=torch.float64)
    return ShadowHand(
        joint_names=tuple(j.name for j in spec.joints),
        link_names=tuple(link.name for link in spec.links),
        lower=torch.tensor([j.lower for j in spec.joints], **f64),
        upper=torch.tensor([j.upper for j in spec.joints], **f64),
        coupled=tuple((c.distal, c.middle) for c in spec.couplings),
        coupling_coef=torch.tensor([[c.coef_distal, c.coef_middle] for c in spec.couplings], **f64),
        coupling_range=torch.tensor([[c.lower, c.upper] for c in spec.couplings], **f64),
        urdf_path=urdf_path(spec),
        tree=tree,
        **_keypoints(spec),
        surface=surface.sample_surface(spec, n_surface_points, seed),
        primitives=prims,
        self_collision=self_collision.build(prims, tree, tuple(link.name for link in spec.links)))


def _keypoints(spec: HandSpec) -> dict[str, torch.Tensor]:
    links = [link.name for link in spec.links]
    link, offset = [], []
    for source in _KEYPOINT_SOURCES:
        if source in spec.sites:
            link.append(spec.sites[source][0])
            offset.append(torch.tensor(spec.sites[source][1], dtype=torch.float64))
        else:
            link.append(links.index(source))
            offset.append(torch.zeros(3, dtype=torch.float64))
    return dict(keypoint_link=torch.tensor(link), keypoint_offset=torch.stack(offset))
