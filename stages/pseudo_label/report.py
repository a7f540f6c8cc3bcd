"""Classifier figures on the labelled pool: accuracy per split, per-class recall, confusion matrix."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.taxonomy import AFFORDANCES, NUM_CLASSES


def confusion(truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """(C, C) int64 counts, rows = true class, columns = predicted class."""
    out = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    np.add.at(out, (truth, predicted), 1)
    return out


def accuracy(truth: np.ndarray, predicted: np.ndarray) -> float | None:
    """Share of correct predictions; None for an empty split."""
    return float((truth == predicted).mean()) if len(truth) else None


def recall_per_class(matrix: np.ndarray) -> dict[int, float]:
    """Recall of each class that has samples."""
    totals = matrix.sum(1)
    return {c: float(matrix[c, c] / totals[c]) for c in range(NUM_CLASSES) if totals[c]}


def plot_confusion(path: Path, matrix: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=110)
    rows = matrix / np.maximum(matrix.sum(1, keepdims=True), 1)
    ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    for (i, j), n in np.ndenumerate(matrix):
        if n:
            ax.text(j, i, str(n), ha="center", va="center", fontsize=8, color="white" if rows[i, j] > 0.5 else "black")
    ax.set_xticks(range(NUM_CLASSES), AFFORDANCES, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(NUM_CLASSES), AFFORDANCES, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
