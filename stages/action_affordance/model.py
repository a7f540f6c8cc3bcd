"""The hand-action affordance network of the image paper (§5.1), with a ResNet-style trunk trained
from scratch (torchvision's ImageNet weights cannot be downloaded here).

    image (B, 3, s, s) ─► trunk ─► f (B, F) ─┬─► head_a: F → hidden → 10 bins ─► softmax · centres = score_a (0-100)
        [second, frozen pathway ─► g (B, F)] ┘   (one per action: pinch, clench, poke, palm)
                                              └─► size: F → 3 (pixel count, longer, shorter side)

With two pathways the heads read [f, g] (B, 2F). ReLUs are `GuidedReLU`s so the same network gives
guided-backprop saliency (§6.1) when `guided(model, True)` is set.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

# Bin centres of the 10-way softmax: its expectation lies in [5, 95] ⊂ [0, 100]. (The public course
# code's weights stretch the range to -11.1…100; we keep the bins inside the score scale.)
BIN_CENTRES = torch.arange(5.0, 100.0, 10.0)  # (10,)


class _GuidedReLUFunction(torch.autograd.Function):
    """Guided backprop (Springenberg et al.): pass a gradient back only where the forward input
    was positive (ReLU's own rule) and the incoming gradient is positive."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return x.clamp(min=0)

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        return grad.clamp(min=0) * (x > 0).to(grad.dtype)


class GuidedReLU(nn.Module):
    def __init__(self):
        super().__init__()
        self.guided = False

    def forward(self, x):
        return _GuidedReLUFunction.apply(x) if self.guided else F.relu(x)


def guided(model: nn.Module, on: bool) -> None:
    for m in model.modules():
        if isinstance(m, GuidedReLU):
            m.guided = on


class Block(nn.Module):
    """ResNet basic block: two 3×3 convs with batch norm and a (projected) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.relu1, self.relu2 = GuidedReLU(), GuidedReLU()
        self.shortcut = nn.Identity() if stride == 1 and c_in == c_out else nn.Sequential(
            nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):                       # (B, c_in, H, W)
        y = self.relu1(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu2(y + self.shortcut(x))  # (B, c_out, H / stride, W / stride)


class Trunk(nn.Module):
    """A small ResNet: 3×3 stem at stride 2, one basic block per width at stride 2, global average pool."""

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, widths[0], 3, 2, 1, bias=False), nn.BatchNorm2d(widths[0]))
        self.relu = GuidedReLU()
        self.blocks = nn.Sequential(*[Block(a, b, 2) for a, b in zip(widths[:1] + widths[:-1], widths)])
        self.features = widths[-1]

    def forward(self, x):                       # (B, 3, s, s)
        y = self.blocks(self.relu(self.stem(x)))  # (B, F, s / 2^(1+len(widths)), ...)
        return y.mean((2, 3))                   # (B, F)


class ActionHead(nn.Module):
    """§5.1: one hidden layer, ReLU, dropout 0.5, 10-way softmax; the score is its expectation."""

    def __init__(self, features: int, hidden: int, dropout: float):
        super().__init__()
        self.hidden = nn.Linear(features, hidden)
        self.relu = GuidedReLU()
        self.dropout = nn.Dropout(dropout)
        self.bins = nn.Linear(hidden, len(BIN_CENTRES))

    def forward(self, f):                       # (B, F)
        p = torch.softmax(self.bins(self.dropout(self.relu(self.hidden(f)))), dim=-1)  # (B, 10)
        return p @ BIN_CENTRES.to(p)            # (B,) in [5, 95]


class AffordanceNet(nn.Module):
    def __init__(self, widths: tuple[int, ...], hidden: int, dropout: float, pathways: int, size_head: bool):
        super().__init__()
        self.trunk = Trunk(widths)
        self.second = Trunk(widths) if pathways == 2 else None
        if self.second is not None:
            self.second.requires_grad_(False)
        features = self.trunk.features * pathways
        self.heads = nn.ModuleList(ActionHead(features, hidden, dropout) for _ in range(4))
        self.size = nn.Linear(features, 3) if size_head else None

    def train(self, mode: bool = True):
        super().train(mode)
        if self.second is not None:
            self.second.eval()                  # frozen: its batch-norm statistics stay fixed too
        return self

    def forward(self, x):                       # (B, 3, s, s)
        f = self.trunk(x)
        if self.second is not None:
            f = torch.cat([f, self.second(x)], dim=1)  # (B, 2F)
        scores = torch.stack([head(f) for head in self.heads], dim=1)  # (B, 4)
        return scores, (self.size(f) if self.size is not None else None)  # (B, 3) standardised log sizes


class CategoryNet(nn.Module):
    """Pre-trains the second pathway on object categories: our stand-in for the paper's frozen
    ImageNet pathway, whose job is to keep what the object is (§5.1)."""

    def __init__(self, widths: tuple[int, ...], categories: int):
        super().__init__()
        self.trunk = Trunk(widths)
        self.classify = nn.Linear(self.trunk.features, categories)

    def forward(self, x):                       # (B, 3, s, s)
        return self.classify(self.trunk(x))     # (B, categories) logits
