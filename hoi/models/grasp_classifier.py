"""A Point-BERT-style classifier of the joint hand–object cloud (Yu et al., Point-BERT, 2022).

Groups (FPS centres + kNN neighbourhoods, `sample_and_group`) become tokens through a mini-PointNet;
a transformer encoder with a CLS token reads them, the position of each token (its centre) embedded by
an MLP and added before every block; the head reads [CLS, max-pool of the tokens] → 256 → classes.

Its input is the joint hand–object cloud, canonicalised (`canonicalise`), FPS-sampled and grouped.
Canonical frame: origin at the centre of the object's bounding box, the axes of the object's own
frame (ingest writes every sample in it), and lengths divided by the object's radius (the largest
distance of an object point from that origin), so every object fits the unit sphere and the hand
keeps its pose relative to it. Each point carries more channels: a flag (1 hand, 0 object); its
contact, exp(−d / CONTACT_SCALE_M) with d the metric distance to the nearest point of the other cloud,
so the network sees which part of the object the hand touches and which of the hand touches it; and
its position in the hand's own frame (axes: the hand model's root orientation; origin: the hand
points' centroid; lengths / HAND_SCALE_M). The hand frame shows the hand's shape, and the object
around it, apart from where the hand is: in the object frame alone the two are confounded, and the
classifier learnt a category's grasps from their placement on its few training instances.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

HAND, OBJECT = 1.0, 0.0
CONTACT_SCALE_M = 0.01   # 1 cm: touching points ~1, a finger's width away ~0.2
HAND_SCALE_M = 0.1       # hand-frame lengths in units of 10 cm (a hand spans about 2)
CHANNELS = 8             # x, y, z, hand flag, contact, x, y, z in the hand frame


def canonicalise(object_points: np.ndarray, hand_points: np.ndarray, hand_rotation: np.ndarray) -> np.ndarray:
    """(P + H, CHANNELS) float32: both clouds in the canonical frame, with the hand flag, contact and the
    position in the hand frame (hand_rotation (3, 3): the hand's axes in the object frame)."""
    from scipy.spatial import cKDTree

    centre = (object_points.min(0) + object_points.max(0)) / 2
    radius = max(float(np.linalg.norm(object_points - centre, axis=1).max()), 1e-6)
    points = np.concatenate([object_points, hand_points])
    flag = np.concatenate([np.full(len(object_points), OBJECT), np.full(len(hand_points), HAND)])
    gap = np.concatenate([cKDTree(hand_points).query(object_points)[0], cKDTree(object_points).query(hand_points)[0]])
    contact = np.exp(-gap / CONTACT_SCALE_M)
    in_hand = (points - hand_points.mean(0)) @ hand_rotation / HAND_SCALE_M
    channels = [(points - centre) / radius, flag[:, None], contact[:, None], in_hand]
    return np.concatenate(channels, axis=1).astype(np.float32)


def fps(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of n farthest points of (M, 3) points, starting from point 0 (deterministic)."""
    import fpsample

    if n >= len(points):
        return np.arange(len(points))
    height = 3 if len(points) <= 4096 else 7
    return np.sort(fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(points, dtype=np.float32), n, h=height,
                                                       start_idx=0)).astype(np.int64)


def sample_and_group(cloud: np.ndarray, num_points: int, groups: int, group_size: int):
    """FPS the (M, C) cloud to N points, then Point-BERT's grouping: G FPS centres, k nearest each.

    Returns the sampled cloud (N, C), neighbourhoods (G, k, C) with xyz relative to their centre, and
    centres (G, 3). A cloud with fewer than N points is padded by repeating points.
    """
    idx = fps(cloud[:, :3], num_points)
    if len(idx) < num_points:
        idx = np.resize(idx, num_points)
    sampled = cloud[idx]                                              # (N, C)
    centre_idx = fps(sampled[:, :3], groups)
    centres = sampled[centre_idx, :3]                                 # (G, 3)
    d2 = ((centres[:, None, :] - sampled[None, :, :3]) ** 2).sum(-1)  # (G, N)
    knn = np.argpartition(d2, group_size - 1, axis=1)[:, :group_size]  # (G, k), unordered
    knn = np.take_along_axis(knn, np.argsort(np.take_along_axis(d2, knn, 1), axis=1, kind="stable"), 1)
    neighbourhoods = sampled[knn].copy()                              # (G, k, C)
    neighbourhoods[..., :3] -= centres[:, None, :]
    return sampled, neighbourhoods, centres


class MiniPointNet(nn.Module):
    """Point-BERT's group encoder: shared MLP, max-pool, concatenate the pooled feature back, MLP, max-pool.

    The shared MLPs are Point-BERT's 1×1 convolutions written as Linear layers on channels-last points
    (the same maps; on CPU a matrix product is several times faster than mkldnn's convolution).
    """

    def __init__(self, in_channels: int, hidden: int, out_channels: int):
        super().__init__()
        self.first = nn.Sequential(nn.Linear(in_channels, hidden), PointNorm(hidden), nn.ReLU(inplace=True),
                                   nn.Linear(hidden, 2 * hidden))
        self.second = nn.Sequential(nn.Linear(4 * hidden, 4 * hidden), PointNorm(4 * hidden), nn.ReLU(inplace=True),
                                    nn.Linear(4 * hidden, out_channels))

    def forward(self, groups: torch.Tensor) -> torch.Tensor:
        B, G, k, C = groups.shape                                   # (B, G, k, C)
        f = self.first(groups.reshape(B * G, k, C))                 # (BG, k, 2h)
        pooled = f.max(dim=1, keepdim=True).values                  # (BG, 1, 2h)
        f = torch.cat([pooled.expand(-1, k, -1), f], dim=-1)        # (BG, k, 4h)
        f = self.second(f).max(dim=1).values                        # (BG, D)
        return f.reshape(B, G, -1)                                  # (B, G, D)


class PointNorm(nn.BatchNorm1d):
    """BatchNorm over every point of every group, for channels-last (..., C) features."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class Block(nn.Module):
    """Pre-norm transformer block: x + MSA(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, width: int, heads: int, mlp_ratio: int = 4):
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(), nn.Linear(mlp_ratio * width, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


class PointBertClassifier(nn.Module):
    def __init__(self, num_classes: int, width: int = 128, depth: int = 4, heads: int = 4, token_hidden: int = 64,
                 head_hidden: int = 256, dropout: float = 0.5, in_channels: int = CHANNELS):
        super().__init__()
        self.tokens = MiniPointNet(in_channels, token_hidden, width)
        self.pos = nn.Sequential(nn.Linear(3, 128), nn.GELU(), nn.Linear(128, width))
        self.cls_token = nn.Parameter(torch.zeros(1, 1, width))
        self.cls_pos = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        self.blocks = nn.ModuleList(Block(width, heads) for _ in range(depth))
        self.norm = nn.LayerNorm(width)
        self.head = nn.Sequential(nn.Linear(2 * width, head_hidden), nn.BatchNorm1d(head_hidden), nn.ReLU(inplace=True),
                                  nn.Dropout(dropout), nn.Linear(head_hidden, num_classes))

    @classmethod
    def from_params(cls, params, num_classes: int) -> "PointBertClassifier":
        return cls(num_classes, params.width, params.depth, params.heads, params.token_hidden,
                   params.head_hidden, params.dropout)

    def forward(self, neighbourhoods: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
        """neighbourhoods (B, G, k, CHANNELS: xyz, hand flag, contact, xyz in the hand frame), centres (B, G, 3)
        → logits (B, classes)."""
        B = centres.shape[0]
        x = torch.cat([self.cls_token.expand(B, -1, -1), self.tokens(neighbourhoods)], dim=1)  # (B, 1+G, D)
        pos = torch.cat([self.cls_pos.expand(B, -1, -1), self.pos(centres)], dim=1)           # (B, 1+G, D)
        for block in self.blocks:
            x = block(x + pos)
        x = self.norm(x)
        feature = torch.cat([x[:, 0], x[:, 1:].max(dim=1).values], dim=-1)                   # (B, 2D)
        return self.head(feature)                                                             # (B, classes)


class GraspClassifier:
    """A trained classifier with its input settings (pseudo_label's model/config.json): the class
    probabilities of (object, hand) pairs, eqs. 31–32 of AffordGrasp's semantic accuracy."""

    def __init__(self, weights_path, config: dict):
        from safetensors.torch import load_file

        self.config = config
        self.model = PointBertClassifier(config["num_classes"], config["width"], config["depth"], config["heads"],
                                         config["token_hidden"], config["head_hidden"], config["dropout"])
        self.model.load_state_dict(load_file(str(weights_path)))
        self.model.eval()

    def probabilities(self, object_points: np.ndarray, hand_points: np.ndarray,
                      hand_rotations: np.ndarray) -> np.ndarray:
        """object_points (P, 3), hand_points (B, H, 3), hand root rotations (B, 3, 3), object frame,
        metres -> (B, classes) float32."""
        c = self.config
        grouped = [sample_and_group(canonicalise(object_points, hand, rotation), c["num_points"], c["groups"],
                                    c["group_size"]) for hand, rotation in zip(hand_points, hand_rotations)]
        neighbourhoods = torch.from_numpy(np.stack([g[1] for g in grouped]))
        centres = torch.from_numpy(np.stack([g[2] for g in grouped]))
        with torch.no_grad():
            return torch.softmax(self.model(neighbourhoods, centres), -1).numpy()
