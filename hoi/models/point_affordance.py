"""The per-point affordance network and its loss (AffordGrasp supplementary §10.2, eqs. 13–17).

Point-BERT-style patches (FPS centres + kNN groups, a mini-PointNet per patch) pass through
transformer blocks that alternate self-attention over patches with cross-attention from the patches
to the instruction (LASO's language-guided fusion): to its pooled sentence embedding, and with
`text_tokens` to its token embeddings as well; patch features are interpolated
back to every point (inverse-distance over the 3 nearest centres, PointNet++'s feature propagation),
joined with the point's own coordinates and normal, and a per-point head gives the sigmoid's logit.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def mlp(*sizes: int) -> nn.Sequential:
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


class Block(nn.Module):
    """Pre-norm: patches ← patches + SelfAttn; (with text) patches ← patches + CrossAttn(patches → text); + MLP."""

    def __init__(self, dim: int, heads: int, cross: bool):
        super().__init__()
        self.norm_self, self.norm_mlp = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross = cross
        if cross:
            self.norm_cross, self.norm_text = nn.LayerNorm(dim), nn.LayerNorm(dim)
            self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = mlp(dim, 4 * dim, dim)

    def forward(self, x, text=None, text_pad=None):
        # x: (B, M, D) patch tokens; text: (B, T, D); text_pad: (B, T) True where padding
        h = self.norm_self(x)
        x = x + self.self_attn(h, h, h, need_weights=False)[0]
        if self.cross:
            t = self.norm_text(text)
            x = x + self.cross_attn(self.norm_cross(x), t, t, key_padding_mask=text_pad, need_weights=False)[0]
        return x + self.mlp(self.norm_mlp(x))


class PointAffordanceNet(nn.Module):
    def __init__(self, dim: int = 64, geo_depth: int = 2, depth: int = 2, heads: int = 4, text_dim: int = 384,
                 text_tokens: bool = False):
        super().__init__()
        self.text_tokens = text_tokens   # False: the patches attend to the pooled sentence embedding alone
        self.patch_embed = mlp(6, 32, dim)               # mini-PointNet on (offset to centre, normal)
        self.patch_pos = mlp(3, 64, dim)
        self.geometry = nn.ModuleList(Block(dim, heads, cross=False) for _ in range(geo_depth))
        self.text_proj = nn.Linear(text_dim, dim)
        self.sentence_proj = nn.Linear(text_dim, dim)
        self.fusion = nn.ModuleList(Block(dim, heads, cross=True) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.point_embed = mlp(15, 64, dim)
        self.point_text = nn.Linear(dim, dim)
        self.head = mlp(2 * dim, 64, 64, 1)

    def forward(self, xyz, normals, centres, groups, nearest, weights, tokens, token_mask, sentence, query=None,
                repeats: int = 1):
        """Geometry of O objects, each with `repeats` instructions (B = O · repeats, object-major):
        xyz, normals: (O, P, 3); centres: (O, M) point indices; groups: (O, M, K) point indices;
        nearest: (O, P, 3) patch indices of each point's 3 nearest centres, weights: (O, P, 3);
        tokens: (B, T, 384), token_mask: (B, T) True where a token is; sentence: (B, 384);
        query: (B, S) the points to predict (all P when None). Returns per-point logits (B, S)."""
        centre_xyz = gather(xyz, centres)                                   # (O, M, 3)
        local = torch.cat([gather(xyz, groups) - centre_xyz[:, :, None], gather(normals, groups)], -1)  # (O, M, K, 6)
        x = self.patch_embed(local).max(dim=2).values + self.patch_pos(centre_xyz)  # (O, M, D)
        for block in self.geometry:
            x = block(x)
        if repeats > 1:   # the text-free encoding is shared by an object's instructions
            x, xyz, normals, centre_xyz, nearest, weights = (
                t.repeat_interleave(repeats, 0) for t in (x, xyz, normals, centre_xyz, nearest, weights))
        s = self.sentence_proj(sentence)[:, None]                            # (B, 1, D): the pooled sentence
        if self.text_tokens:
            text = torch.cat([s, self.text_proj(tokens)], 1)                 # (B, 1 + T, D)
            pad = torch.cat([torch.zeros_like(token_mask[:, :1]), ~token_mask], 1)  # (B, 1 + T)
        else:
            text, pad = s, torch.zeros_like(token_mask[:, :1])               # (B, 1, D), (B, 1)
        for block in self.fusion:
            x = block(x, text, pad)
        x = self.norm(x)
        if query is not None:
            xyz, normals = gather(xyz, query), gather(normals, query)        # (B, S, 3)
            nearest, weights = gather(nearest, query), gather(weights, query)  # (B, S, 3)
        up = (gather(x, nearest) * weights[..., None]).sum(2)               # (B, S, D) feature propagation
        offsets = xyz[:, :, None] - gather(centre_xyz, nearest)             # (B, S, 3, 3) to the 3 nearest centres
        geometry = torch.cat([xyz, normals, offsets.flatten(2)], -1)        # (B, S, 15)
        point = self.point_embed(geometry) * self.point_text(s)             # (B, S, D) text-gated
        return self.head(torch.cat([up, point], -1)).squeeze(-1)            # (B, S)


def gather(values, index):
    """values: (B, N, C); index: (B, ...) ints into N → (B, ..., C)."""
    B, C = values.shape[0], values.shape[-1]
    flat = index.reshape(B, -1)
    out = torch.gather(values, 1, flat[..., None].expand(-1, -1, C))
    return out.reshape(*index.shape, C)


def focal_loss(logits, g, alpha: float, gamma: float):
    """Eq. 13: −1/N_points Σ_ij [α (1−p)^γ g log p + (1−α) p^γ (1−g) log(1−p)]; logits, g: (B, P).
    log p and log(1−p) come from logsigmoid, which stays finite where p rounds to 0 or 1."""
    p = torch.sigmoid(logits)
    terms = (alpha * (1 - p) ** gamma * g * F.logsigmoid(logits)
             + (1 - alpha) * p ** gamma * (1 - g) * F.logsigmoid(-logits))
    return -terms.sum() / logits.numel()


def dice_loss(p, g, eps: float = 1e-6):
    """Eqs. 14–16: 1/N Σ_i (2 − Dice_pos − Dice_neg), symmetric over the positive and negative class."""
    pos = 2 * (p * g).sum(1) / (p.sum(1) + g.sum(1) + eps)
    neg = 2 * ((1 - p) * (1 - g)).sum(1) / ((1 - p).sum(1) + (1 - g).sum(1) + eps)
    return (2 - pos - neg).mean()


def affordance_loss(logits, g, alpha: float, gamma: float, dice_weight: float):
    """Eq. 17: L = L_focal + λ L_dice. Returns (total, focal, dice)."""
    focal, dice = focal_loss(logits, g, alpha, gamma), dice_loss(torch.sigmoid(logits), g)
    return focal + dice_weight * dice, focal, dice


# --- the network's input: a cloud normalised to its box and cut into patches -----------------------
def normalise(points: np.ndarray) -> np.ndarray:
    """(O, P, 3): each cloud's bbox centred at 0 and scaled so that its largest half-extent is 1."""
    lo, hi = points.min(1, keepdims=True), points.max(1, keepdims=True)
    half = (hi - lo).max(-1, keepdims=True) / 2
    return ((points - (lo + hi) / 2) / np.maximum(half, 1e-9)).astype(np.float32)


def patches(cloud: np.ndarray, M: int, K: int):
    """FPS centres (M,), their K nearest points (M, K), each point's 3 nearest centres (P, 3) and weights."""
    import fpsample
    from scipy.spatial import cKDTree

    centres = np.sort(fpsample.bucket_fps_kdline_sampling(cloud, M, h=5, start_idx=0)).astype(np.int64)
    groups = cKDTree(cloud).query(cloud[centres], k=K)[1].reshape(M, K).astype(np.int64)
    dist, nearest = cKDTree(cloud[centres]).query(cloud, k=min(3, M))
    dist, nearest = dist.reshape(len(cloud), -1), nearest.reshape(len(cloud), -1)
    w = 1.0 / np.maximum(dist, 1e-8)
    w /= w.sum(1, keepdims=True)
    if w.shape[1] < 3:   # fewer than 3 centres: repeat the nearest one with weight 0
        pad = 3 - w.shape[1]
        nearest = np.concatenate([nearest, np.repeat(nearest[:, :1], pad, 1)], 1)
        w = np.concatenate([w, np.zeros((len(w), pad))], 1)
    return centres, groups, nearest.astype(np.int64), w.astype(np.float32)


def yaw_turns(n: int) -> torch.Tensor:
    """(n, 3, 3) float32 turns about +z by k · 360° / n, k = 0 … n − 1 (the first is the identity)."""
    angles = torch.arange(n, dtype=torch.float64) * 2 * math.pi / n
    cos, sin, zero, one = angles.cos(), angles.sin(), torch.zeros_like(angles), torch.ones_like(angles)
    return torch.stack([cos, -sin, zero, sin, cos, zero, zero, zero, one], 1).view(n, 3, 3).float()


def turned(xyz: torch.Tensor, normals: torch.Tensor, rotations: torch.Tensor):
    """Clouds (n, P, 3) and normals turned by rotations (n, 3, 3), then re-normalised to their own
    bounding box as a cloud given in that pose would be (a rotation and a uniform scale keep every
    distance order, so patches carry over)."""
    xyz, normals = xyz @ rotations.transpose(1, 2), normals @ rotations.transpose(1, 2)
    lo, hi = xyz.min(1, keepdim=True).values, xyz.max(1, keepdim=True).values
    half = (hi - lo).max(-1, keepdim=True).values / 2
    return (xyz - (lo + hi) / 2) / half.clamp_min(1e-9), normals


@torch.no_grad()
def voted_probabilities(net: PointAffordanceNet, inputs: dict, votes: int) -> torch.Tensor:
    """Per-point probabilities (B, P), the mean over `votes` turns of each cloud about +z (yaw_turns;
    1: the cloud as it is); inputs are PointAffordanceNet.forward's keyword arguments."""
    if votes <= 1:
        return torch.sigmoid(net(**inputs))
    total = 0
    for turn in yaw_turns(votes):
        xyz, normals = turned(inputs["xyz"], inputs["normals"], turn.expand(len(inputs["xyz"]), 3, 3))
        total = total + torch.sigmoid(net(**{**inputs, "xyz": xyz, "normals": normals}))
    return total / votes


def snap_to_bank(sentence: np.ndarray, bank: np.ndarray, k: int, temperature: float) -> np.ndarray:
    """The instruction retrieved among the training instructions: each sentence embedding (n, 384), unit,
    replaced by Σ_j w_j b_j / ‖Σ_j w_j b_j‖ over its k nearest bank sentences b_j (bank (N, 384), unit),
    w = softmax_j(cos(s, b_j) / temperature); k = 0 returns the sentences unchanged."""
    if k <= 0 or not len(bank):
        return sentence
    k = min(k, len(bank))
    cos = sentence @ bank.T                                                 # (n, N)
    top = np.argsort(-cos, axis=1, kind="stable")[:, :k]                    # (n, k)
    near = np.take_along_axis(cos, top, 1)
    w = np.exp((near - near.max(1, keepdims=True)) / temperature)
    mean = np.einsum("nk,nkd->nd", w / w.sum(1, keepdims=True), bank[top])  # (n, 384)
    return (mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-9)).astype(np.float32)


def load_network(weights_path, config: dict) -> PointAffordanceNet:
    """A trained network from its safetensors weights and its config (point_affordance's model/config.json)."""
    from safetensors.torch import load_file

    net = PointAffordanceNet(config["dim"], config["geo_depth"], config["depth"], config["heads"], config["text_dim"],
                             config["text_tokens"])
    net.load_state_dict(load_file(str(weights_path)))
    return net.eval()


def load_text_bank(path) -> np.ndarray:
    """(N, 384) float32: the sentence embeddings of the instructions the network was trained on."""
    from safetensors.numpy import load_file

    return load_file(str(path))["sentences"]


def affordance_map(net: PointAffordanceNet, config: dict, bank: np.ndarray, points: np.ndarray, normals: np.ndarray,
                   sentence: np.ndarray, tokens: np.ndarray, token_mask: np.ndarray) -> np.ndarray:
    """(P,) float32 probability per point that it affords what the instruction asks, for one cloud
    (points (P, 3) in any units, normalised here; normals (P, 3)) and one instruction's embedding
    (sentence (384,), tokens (T, 384), token_mask (T,)), its sentence snapped to the training bank
    (N, 384) as config's text_snap and text_snap_temperature say, averaged over its yaw_votes turns."""
    sentence = snap_to_bank(sentence[None], bank, config["text_snap"], config["text_snap_temperature"])[0]
    xyz = normalise(points[None].astype(np.float32))[0]
    centres, groups, nearest, weights = patches(xyz, min(config["groups"], len(xyz)),
                                                min(config["group_size"], len(xyz)))

    def one(array, dtype=None):
        tensor = torch.from_numpy(np.array(array))[None]
        return tensor.to(dtype) if dtype else tensor

    inputs = dict(xyz=one(xyz), normals=one(normals, torch.float32), centres=one(centres), groups=one(groups),
                  nearest=one(nearest), weights=one(weights), tokens=one(tokens, torch.float32),
                  token_mask=one(token_mask), sentence=one(sentence, torch.float32))
    return voted_probabilities(net, inputs, config.get("yaw_votes", 1))[0].numpy()
