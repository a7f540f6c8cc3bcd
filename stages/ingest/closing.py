"""Closing: fit the open hand where its collision geometry clears the object, then close it.

Fitting rolls the hand about the approach axis and backs it off (`Closer.fit`). Closing is GraspIt's
auto-grasp, batched over candidates and closing levels: each closing finger moves from its open to
its closed shape and stops at first contact with the object. The thumb is not closed along a path but
chosen from a grid of its postures (`Closer.place_thumb`): the touching posture that opposes the
fingers most.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from hoi.grasp.judge import CONTACT_M, SELF_PENETRATION_M
from hoi.grasp.scene import GraspScene, points_on_links
from hoi.shadowhand import collision
from hoi.shadowhand.rotations import matrix_to_rot6d, rot6d_to_matrix
from stages.ingest.actions import ACTION_SHAPES
from stages.ingest.placement import Candidates

# Links of each finger that closing moves (its contact stops it).
CHAINS = {
    "FF": ("ffproximal", "ffmiddle", "ffdistal"), "MF": ("mfproximal", "mfmiddle", "mfdistal"),
    "RF": ("rfproximal", "rfmiddle", "rfdistal"), "LF": ("lfproximal", "lfmiddle", "lfdistal"),
    "TH": ("thproximal", "thmiddle", "thdistal"),
}
CLOSING_LEVELS = 16        # steps from the open to the closed shape
TOUCH_M = -0.0005         # a closing finger stops when its collision geometry just presses into the surface
FIT_ROLLS = 12              # roll angles tried when fitting the open hand (a multiple of 2)
FIT_OFFSETS_M = (0.0, 0.003, 0.007, 0.015)  # back-offs along the approach tried when fitting
FIT_DEPTH_M = 0.002        # a fitted open hand may press this deep (its anchor is placed touching)
THUMB_GRID = (5, 4, 3, 2, 4)  # grid points per thumb joint, THJ4 … THJ0 (480 postures)
THUMB_SHORTLIST = 8        # best thumb postures checked for self-collision


class Closer:
    """Fits and closes placed hands on one scene's object."""

    def __init__(self, scene: GraspScene):
        self.scene = scene
        hand = scene.hand
        # Clearance uses the collision primitives (not the visual surface): they are what physics sees.
        self.solids = hand.primitives.solids()
        self.chain_solids = {finger: torch.nonzero(torch.isin(self.solids.link, scene.links(links)))[:, 0]
                             for finger, links in CHAINS.items()}
        self.object_points = torch.tensor(scene.points, dtype=torch.float32)[None]     # (1, N, 3)
        self.thumb_solids = self.solids.select(self.chain_solids["TH"].tolist())
        self.thumb_pads = scene.group("thumb_tip")              # counts for "thumb" too
        self.finger_pads = scene.pad_points(("ffmiddle", "ffdistal", "mfmiddle", "mfdistal", "rfmiddle", "rfdistal"))
        self.thumb_joints = torch.tensor([hand.joint_names.index(f"THJ{i}") for i in range(4, -1, -1)])
        low, high = hand.lower[self.thumb_joints], hand.upper[self.thumb_joints]
        axes = [torch.linspace(float(a), float(b), n) for a, b, n in zip(low, high, THUMB_GRID)]
        self.thumb_grid = torch.cartesian_prod(*axes)                   # (G, 5): THJ4 … THJ0

    def close(self, candidates: Candidates) -> Candidates:
        """Fit the open hand where its collision geometry clears the object (`fit`), then auto-grasp:
        each closing finger moves from open towards closed, whole until any of its links comes within
        TOUCH_M of the object, then with its knuckle (MCP) frozen until the middle or distal phalanx
        does; then the thumb (`place_thumb`). Returns the candidates with their new poses."""
        hand = self.scene.hand
        candidates = self.fit(candidates)
        closes = {finger: torch.tensor([finger in ACTION_SHAPES[a].closing for a in candidates.action])
                  for finger in CHAINS}
        q = candidates.q_open.clone()
        for stage in ("whole", "distal"):
            frozen = {f"{finger}J2" for finger in CHAINS} | {"THJ4", "THJ3"} if stage == "distal" else set()
            moving = torch.tensor([name not in frozen for name in hand.joint_names])
            levels = self.first_contact(candidates, q, moving)
            for finger, level in levels.items():
                finger_joints = torch.tensor([name.startswith(finger) and name not in frozen
                                              for name in hand.joint_names])
                share = torch.where(closes[finger], level, torch.zeros_like(level))[:, None]   # (B, 1)
                q = torch.where(finger_joints, q + share * (candidates.prior - q), q)
        q = self.place_thumb(candidates, q)
        return dataclasses.replace(candidates, q_reduced=hand.reduce(hand.couple(q)))

    def fit(self, candidates: Candidates) -> Candidates:
        """Roll the open hand about the approach axis through its anchor, and back it off along the
        approach by the least of FIT_OFFSETS_M, to the pose whose collision geometry clears the object
        most. Rolling comes first so that the anchor keeps its contact; wrapping hands may only turn
        half-way (their fingers must stay across the part's axis)."""
        c = candidates
        B, R, n_offsets = len(c.action), FIT_ROLLS, len(FIT_OFFSETS_M)
        angle = torch.arange(R) * (2 * np.pi / R)                                      # (R,)
        wrap = torch.tensor([ACTION_SHAPES[a].wrap_axis for a in c.action])
        allowed = ~wrap[:, None] | (torch.arange(R) % (R // 2) == 0)[None]             # (B, R)
        spin = axis_angle(c.approach[:, None].expand(B, R, 3), angle[None].expand(B, R))  # (B, R, 3, 3)
        rot = spin @ rot6d_to_matrix(c.rot6d)[:, None]                                # (B, R, 3, 3)
        trans = c.anchor[:, None] + (spin @ (c.trans - c.anchor)[:, None, :, None])[..., 0]    # (B, R, 3)
        offsets = torch.tensor(FIT_OFFSETS_M)
        trans = trans[:, :, None] + offsets[None, None, :, None] * c.approach[:, None, None]   # (B, R, n_offsets, 3)
        rot = rot[:, :, None].expand(B, R, n_offsets, 3, 3)
        q = c.q_open[:, None, None].expand(B, R, n_offsets, -1)
        clear = self.clearance(trans.reshape(-1, 3), rot.reshape(-1, 3, 3), q.reshape(B * R * n_offsets, -1),
                               every=4).amin(1).view(B, R, n_offsets)
        clear = torch.where(allowed[:, :, None], clear, torch.full_like(clear, -np.inf))
        ok = (clear > -FIT_DEPTH_M).any(1)                                             # (B, n_offsets)
        first = torch.where(ok.any(1), ok.float().argmax(1), torch.full((B,), n_offsets - 1))
        roll = clear[torch.arange(B), :, first].argmax(1)
        return dataclasses.replace(c, trans=trans[torch.arange(B), roll, first],
                                   rot6d=matrix_to_rot6d(rot[torch.arange(B), roll, first]))

    def first_contact(self, candidates: Candidates, q: torch.Tensor, moving: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per finger, the largest share s of the way from q to the closed shape (moving joints only)
        at which the finger's collision geometry is still clear of the object: {finger: (B,) in [0, 1]}."""
        c = candidates
        B, K = len(q), CLOSING_LEVELS
        s = torch.linspace(0, 1, K)
        path = q[:, None] + s[None, :, None] * ((c.prior - q) * moving)[:, None]          # (B, K, 24)
        clear = self.clearance(c.trans.repeat_interleave(K, 0), rot6d_to_matrix(c.rot6d).repeat_interleave(K, 0),
                               self.scene.hand.couple(path.reshape(B * K, -1)), every=2)  # (B K, K_prims)
        out = {}
        for finger, solids in self.chain_solids.items():
            blocked = (clear[:, solids].amin(1) < TOUCH_M).view(B, K)
            first = torch.where(blocked.any(1), blocked.float().argmax(1), torch.full((B,), K))
            out[finger] = s[(first - 1).clamp(min=0)]
        return out

    def place_thumb(self, candidates: Candidates, q: torch.Tensor) -> torch.Tensor:
        """For actions that need the thumb, the thumb posture (from a grid over its 5 joints) whose pads
        come closest to the target part while its collision geometry stays out of the object. Closing
        the thumb along one path misses the object more often than not: its joints swing it on a cone."""
        c, hand, grid = candidates, self.scene.hand, self.thumb_grid                # grid: (G, 5)
        needs = torch.tensor([ACTION_SHAPES[a].needs_thumb for a in c.action])
        if not needs.any():
            return q
        rows = torch.nonzero(needs)[:, 0]
        B, G = len(rows), len(grid)
        trial = q[rows].repeat_interleave(G, 0)                           # (B G, 24)
        trial[:, self.thumb_joints] = grid.repeat(B, 1)
        rot = rot6d_to_matrix(c.rot6d[rows]).repeat_interleave(G, 0)
        with torch.no_grad():
            poses = hand.forward_kinematics(c.trans[rows].repeat_interleave(G, 0), rot, trial)
            pads = points_on_links(poses, hand.surface.link[self.thumb_pads], hand.surface.points[self.thumb_pads])
            targets = c.targets[rows, ::4].repeat_interleave(G, 0)                         # pads: (B G, P, 3)
            gap, nearest = (torch.cdist(pads, targets).amin(2) + self.scene.sdf(pads).abs()).min(1)   # (B G,)
            gap = gap.view(B, G)
            thumb_contact = pads[torch.arange(B * G), nearest].view(B, G, 3)
            finger_pads = points_on_links(poses[::G], hand.surface.link[self.finger_pads],
                                          hand.surface.points[self.finger_pads])
            spread = (thumb_contact - finger_pads.mean(1)[:, None]).norm(dim=2)                    # (B, G)
            near = self.object_points[:, ::8].expand(B * G, -1, -1)
            clear = collision.primitive_distances(self.thumb_solids, poses, near).amin(1).amin(1).view(B, G)
        # Touching postures first, and among them the one that opposes the fingers most (a thumb
        # beside the index holds nothing); else the nearest.
        free = clear > TOUCH_M
        touching = free & (gap < CONTACT_M - 0.002)
        score = torch.where(touching, -spread, gap)
        score = torch.where(free & (touching == touching.any(1, keepdim=True)), score,
                            torch.full_like(score, float("inf")))
        best = self.free_of_self_collision(c, rows, q, score)
        found = torch.isfinite(score[torch.arange(B), best])
        q = q.clone()
        q[rows[found][:, None], self.thumb_joints[None]] = grid[best[found]]
        return q

    def free_of_self_collision(self, candidates: Candidates, rows, q, score) -> torch.Tensor:
        """Per row, the best-scoring of its THUMB_SHORTLIST best thumb postures that does not hit the
        rest of the hand (checked on those only: the self-collision test costs as much as the whole
        grid search)."""
        B, k, hand = len(rows), THUMB_SHORTLIST, self.scene.hand
        top = score.topk(k, dim=1, largest=False).indices                             # (B, k)
        trial = q[rows].repeat_interleave(k, 0)
        trial[:, self.thumb_joints] = self.thumb_grid[top.reshape(-1)]
        with torch.no_grad():
            poses = hand.forward_kinematics(candidates.trans[rows].repeat_interleave(k, 0),
                                            rot6d_to_matrix(candidates.rot6d[rows]).repeat_interleave(k, 0), trial)
            hits = (hand.self_penetration(poses) > SELF_PENETRATION_M).view(B, k)
        first = torch.where(hits.all(1), torch.zeros(B, dtype=torch.long), (~hits).float().argmax(1))
        return top[torch.arange(B), first]

    def clearance(self, trans, rot, q, every: int = 1) -> torch.Tensor:
        """(N, K): for N poses, the signed distance from the object (every `every`-th of its points)
        to each of the K hand solids, the smallest over the points."""
        with torch.no_grad():
            poses = self.scene.hand.forward_kinematics(trans, rot, q)
            points = self.object_points[:, ::every].expand(len(trans), -1, -1)
            return collision.primitive_distances(self.solids, poses, points).amin(1)   # (N, K)


def axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) about unit axes (..., 3) by angles (...) (Rodrigues)."""
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).view(*axis.shape[:-1], 3, 3)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3) + s * k + (1 - c) * (k @ k)
