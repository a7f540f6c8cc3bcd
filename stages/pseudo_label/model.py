"""A Point-BERT-style classifier of the joint hand–object cloud (Yu et al., Point-BERT, 2022).

Groups (FPS centres + kNN neighbourhoods, made in `cloud.py`) become tokens through a mini-PointNet;
a transformer encoder with a CLS token reads them, the position of each token (its centre) embedded by
an MLP and added before every block; the head reads [CLS, max-pool of the tokens] → 256 → classes.
"""
from __future__ import annotations

import torch
from torch import nn

from stages.pseudo_label.cloud import CHANNELS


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
