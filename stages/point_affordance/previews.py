"""Heat-map renders: an object's points coloured by predicted affordance, beside its ground truth."""
from __future__ import annotations

import textwrap

import numpy as np


def render(path, xyz: np.ndarray, prediction: np.ndarray, truth: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 4.4), dpi=80)
    for k, (values, name) in enumerate(((prediction, "predicted"), (truth, "ground truth"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=values, cmap="inferno", vmin=0, vmax=1, s=3, linewidths=0)
        ax.view_init(elev=25, azim=-60)
        ax.set_box_aspect(np.ptp(xyz, axis=0) + 1e-6)
        ax.set_axis_off()
        ax.set_title(name, fontsize=9)
    fig.suptitle("\n".join(textwrap.wrap(title, 70)), fontsize=9)
    fig.savefig(path)
    plt.close(fig)
