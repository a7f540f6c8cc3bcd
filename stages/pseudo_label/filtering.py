"""Which predictions to accept: the 3σ confidence rule of §10.1 and the rules it is compared with.

Sigma rule: for each class c, the top-class confidences of the labelled val samples that the model
classifies correctly as c have mean μ_c and standard deviation σ_c (sample std, ddof = 1); an
unlabelled prediction of class c is accepted iff its confidence ≥ μ_c − k·σ_c (k = 3).

Small val sets leave σ_c undefined (fewer than two correct predictions of c; a class may even be
absent from the labelled pool). Then the class uses the pooled μ, σ of all correct val predictions,
and if even those are fewer than `min_val_per_class`, the fixed `fallback_threshold`. Every threshold
is recorded with its source and the number of val samples behind it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOURCES = ("class", "pooled", "fallback", "fixed", "all")


@dataclass(frozen=True)
class Threshold:
    value: float
    source: str      # one of SOURCES
    n: int           # correct val predictions behind it
    mean: float = float("nan")
    std: float = float("nan")


def _sigma(confidences: np.ndarray, k: float, source: str) -> Threshold:
    mean, std = float(confidences.mean()), float(confidences.std(ddof=1))
    return Threshold(mean - k * std, source, len(confidences), mean, std)


def thresholds(params, num_classes: int, val_probs: np.ndarray, val_labels: np.ndarray) -> list[Threshold]:
    """One threshold per class from the val predictions (val_probs (n, C), val_labels (n,))."""
    if params.rule == "all":
        return [Threshold(0.0, "all", 0) for _ in range(num_classes)]
    if params.rule == "fixed":
        return [Threshold(params.fixed_threshold, "fixed", 0) for _ in range(num_classes)]
    predicted = val_probs.argmax(1) if len(val_probs) else np.zeros(0, np.int64)
    confidence = val_probs.max(1) if len(val_probs) else np.zeros(0, np.float32)
    correct = predicted == val_labels
    pooled = confidence[correct]
    if len(pooled) >= params.min_val_per_class:
        shared = _sigma(pooled, params.sigma_k, "pooled")
    else:
        shared = Threshold(params.fallback_threshold, "fallback", len(pooled))
    out = []
    for c in range(num_classes):
        own = confidence[correct & (predicted == c)]
        out.append(_sigma(own, params.sigma_k, "class") if len(own) >= params.min_val_per_class else shared)
    return out


def accept(probs: np.ndarray, limits: list[Threshold]) -> np.ndarray:
    """(n,) bool: the predictions (argmax of probs (n, C)) whose confidence reaches their class's threshold."""
    if not len(probs):
        return np.zeros(0, bool)
    predicted, confidence = probs.argmax(1), probs.max(1)
    values = np.array([t.value for t in limits], dtype=np.float64)
    return confidence.astype(np.float64) >= values[predicted]
