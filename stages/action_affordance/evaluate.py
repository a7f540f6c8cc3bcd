"""§5.3's figures: RMSE, Pearson r, Murray-Gordo accuracy; the random-agent lower bound and the
Monte Carlo noise ceiling; and, for the synthetic crowd only, the accuracy of its sealed latent scores."""
from __future__ import annotations

import numpy as np

from schemas import images as layout


def accuracy(truth: np.ndarray, pred: np.ndarray, medians: np.ndarray) -> np.ndarray:
    """(4,) Murray & Gordo: binarise truth and prediction at the truth's median per action; share agreeing."""
    return np.mean((truth > medians) == (pred > medians), axis=0)


def rmse(truth, pred) -> np.ndarray:
    return np.sqrt(np.mean((truth - pred) ** 2, axis=0))


def pearson(truth, pred) -> np.ndarray:
    t, q = truth - truth.mean(0), pred - pred.mean(0)
    return (t * q).sum(0) / np.sqrt((t ** 2).sum(0) * (q ** 2).sum(0) + 1e-12)


def random_agent(truth, medians, rng, n: int) -> np.ndarray:
    """(n, 4) accuracies of agents scoring uniformly in 0-100."""
    return np.stack([accuracy(truth, rng.uniform(0, 100, truth.shape), medians) for _ in range(n)])


def noise_ceiling(truth, ratings: list[dict], image_ids: list[str], medians, rng, n: int):
    """(n, 4) accuracies of simulated single annotators (MCnc, §5.3). The measurement error is the mean
    variance of an annotator's 4 familiarity answers on one image; an image's annotator distribution
    is N(mean, sample variance - measurement error). Returns the accuracies and the error variance."""
    index = {i: k for k, i in enumerate(image_ids)}
    familiar: dict[tuple[str, str], list[float]] = {}
    scores: dict[tuple[int, int], list[float]] = {}
    for r in ratings:
        if r["image_id"] not in index:
            continue
        familiar.setdefault((r["worker_id"], r["image_id"]), []).append(r["familiarity"])
        scores.setdefault((index[r["image_id"]], layout.HAND_ACTIONS.index(r["action"])), []).append(r["score"])
    measurement = float(np.mean([np.var(v, ddof=1) for v in familiar.values() if len(v) > 1]))
    variance = np.zeros(truth.shape)
    for (i, a), v in scores.items():
        variance[i, a] = max(np.var(v, ddof=1) - measurement, 0.0) if len(v) > 1 else 0.0
    sd = np.sqrt(variance)
    sims = np.stack([accuracy(truth, truth + rng.normal(size=truth.shape) * sd, medians) for _ in range(n)])
    return sims, measurement


def latent_accuracy(crowd_path, image_ids, truth, medians) -> np.ndarray | None:
    """(4,) accuracy of the synthetic crowd's noise-free latent scores; None for a real crowd."""
    latent = layout.sealed_latent(crowd_path, purpose="evaluation: the best accuracy a noise-free predictor gets")
    if not latent:
        return None
    return accuracy(truth, np.array([latent[i] for i in image_ids]), medians)


def plot_bounds(path, model_acc: np.ndarray, random: np.ndarray, ceiling: np.ndarray) -> None:
    """The paper's Fig. 4: per action, the random agents' (blue) and the noise ceiling's (red)
    accuracy distributions, and the model's accuracy (black)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(layout.HAND_ACTIONS) + ["mean"]
    def with_mean(a):
        return np.concatenate([a, a.mean(-1, keepdims=True)], axis=-1)

    model, rnd, ceil = with_mean(model_acc[None])[0], with_mean(random), with_mean(ceiling)
    fig, axes = plt.subplots(1, 5, figsize=(15, 3), sharey=True)
    for k, (ax, name) in enumerate(zip(axes, names)):
        ax.hist(rnd[:, k], bins=30, color="tab:blue", alpha=0.7, density=True, label="random agent")
        ax.hist(ceil[:, k], bins=30, color="tab:red", alpha=0.7, density=True, label="noise ceiling")
        ax.axvline(model[k], color="black", lw=2, label="model")
        ax.set_title(name)
        ax.set_xlabel("accuracy")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
