"""Per-point affordance metrics, as 3D AffordanceNet's and LASO's evaluation code computes them.

Ground truth is binarised at ≥ 0.5; AUC is the ROC AUC of one shape; aIoU the mean IoU over the
thresholds linspace(0, 1, 20) (prediction ≥ threshold); SIM = Σ min(p/Σp, g/Σg); MAE = mean |p − g|.
A shape with no positive point has no AUC, aIoU or SIM (NaN): it is skipped in their means.
"""
from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

THRESHOLDS = np.linspace(0, 1, 20)


def auc(p: np.ndarray, g: np.ndarray) -> float:
    """ROC AUC by the rank-sum (Mann–Whitney U) identity, ties counted half."""
    pos = g >= 0.5
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(p)
    return float((ranks[pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def aiou(p: np.ndarray, g: np.ndarray) -> float:
    pos = g >= 0.5
    if not pos.any():
        return float("nan")
    masks = p[None, :] >= THRESHOLDS[:, None]                 # (20, P)
    inter = (masks & pos).sum(1)
    union = (masks | pos).sum(1)
    return float(np.mean(inter / np.maximum(union, 1)))


def sim(p: np.ndarray, g: np.ndarray) -> float:
    if g.sum() <= 0:
        return float("nan")
    return float(np.minimum(p / max(p.sum(), 1e-12), g / g.sum()).sum())


def mae(p: np.ndarray, g: np.ndarray) -> float:
    return float(np.abs(p - g).mean())


def score(p: np.ndarray, g: np.ndarray) -> dict[str, float]:
    return {"aiou": aiou(p, g), "auc": auc(p, g), "sim": sim(p, g), "mae": mae(p, g)}


def summarise(items: list[dict], prefix: str) -> dict[str, float]:
    """Means of the four metrics over `items` (NaNs skipped), as {prefix_aiou: ..., prefix_items: n}."""
    out = {f"{prefix}_items": len(items)}
    for name in ("aiou", "auc", "sim", "mae"):
        values = np.array([i[name] for i in items], float)
        values = values[~np.isnan(values)]
        if len(values):
            out[f"{prefix}_{name}"] = float(values.mean())
    return out
