"""Evaluation against the unlabelled pool's sealed truth: measures pseudo-labels, never makes them.

Nothing here feeds training, thresholds or the choice of samples; its numbers go to metrics only
(and to the simulated review, which stands in for people on the synthetic world).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.ingest import UNLABELLED, sealed_truth


def true_labels(ingest: Path, sample_ids: list[str], purpose: str) -> np.ndarray:
    """(n,) int64 true labels of the given unlabelled samples."""
    truth = sealed_truth(ingest, purpose=purpose)
    missing = [s for s in sample_ids if s not in truth]
    if missing:
        raise ValueError(f"{ingest}: sealed truth lacks {len(missing)} unlabelled sample(s), e.g. {missing[0]!r}")
    return np.array([truth[s] for s in sample_ids], dtype=np.int64)


def precision(labels: np.ndarray, truth: np.ndarray) -> float | None:
    """Share of labels equal to the truth, over the samples whose truth is known (datasets such as
    OakInk carry no class: their truth is UNLABELLED); None when there are none."""
    known = truth != UNLABELLED
    return float((labels[known] == truth[known]).mean()) if known.any() else None
