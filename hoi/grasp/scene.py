"""One object and the hand that grasps it: what placing, refining and judging a grasp all read."""
from __future__ import annotations

import numpy as np
import torch

from hoi.shadowhand import ShadowHand

# Pad-point groups, by the links they lie on: the parts of the hand a grasp may need on the object.
FINGER_LINKS = {
    "palm": ("palm",),
    "thumb": ("thmiddle", "thdistal"),
    "index": ("ffmiddle", "ffdistal"),
    "middle": ("mfmiddle", "mfdistal"),
    "ring": ("rfmiddle", "rfdistal"),
    "little": ("lfmiddle", "lfdistal"),
    "thumb_tip": ("thdistal",),
    "index_tip": ("ffdistal",),
    "middle_tip": ("mfdistal",),
    "finger_pads": ("ffproximal", "mfproximal", "rfproximal", "ffmiddle", "mfmiddle", "rfmiddle"),
}


class GraspScene:
    """An object instance in its own frame (surface sample, part of each point, SDF) and the hand,
    with the hand's surface points grouped by FINGER_LINKS (pad points only)."""

    def __init__(self, hand: ShadowHand, points: np.ndarray, normals: np.ndarray, part_index: np.ndarray,
                 sdf):
        self.hand = hand
        self.points = points            # (N, 3) object surface sample
        self.normals = normals          # (N, 3) outward unit normals
        self.part_index = part_index    # (N,) part of each point
        self.sdf = sdf                  # hoi.objects.sdf.ObjectSDF: grid SDF, exact `signed_distance`
        self.group_names = tuple(FINGER_LINKS)
        self.group_points = [self.pad_points(links) for links in FINGER_LINKS.values()]  # G × (P_g,)
        empty = [g for g, idx in zip(self.group_names, self.group_points) if not len(idx)]
        if empty:
            raise ValueError(f"hand surface sample of {len(hand.surface.link)} points has no pad points on "
                             f"{', '.join(empty)}; use more hand points")

    def links(self, names) -> torch.Tensor:
        """(len(names),) indices of the named hand links."""
        return torch.tensor([self.hand.link_names.index(name) for name in names])

    def pad_points(self, link_names) -> torch.Tensor:
        """(P,) indices of the hand's surface points that are pad (contact) points on the named links."""
        surface = self.hand.surface
        return torch.nonzero(surface.contact & torch.isin(surface.link, self.links(link_names)))[:, 0]

    def group(self, name: str) -> torch.Tensor:
        return self.group_points[self.group_names.index(name)]


def points_on_links(poses: torch.Tensor, link: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Points fixed in links: poses (B, L, 4, 4), link (P,), local (P, 3) -> world (B, P, 3)."""
    pose = poses[:, link]
    return (pose[..., :3, :3] @ local[..., None])[..., 0] + pose[..., :3, 3]
