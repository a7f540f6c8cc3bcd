"""Contact sheets: rows of panels, each an object's points with a hand's (generated or data) over them."""
from __future__ import annotations

import numpy as np


def contact_sheet(path, object_points: np.ndarray, rows: list[list[tuple[str, np.ndarray | None]]],
                  title: str) -> None:
    """rows: per row, its panels as (caption, hand points (H, 3) or None for the object alone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = max(len(r) for r in rows)
    fig = plt.figure(figsize=(3 * columns, 3 * len(rows)), dpi=70)
    for i, row in enumerate(rows):
        for j, (caption, hand) in enumerate(row):
            ax = fig.add_subplot(len(rows), columns, i * columns + j + 1, projection="3d")
            ax.scatter(*object_points.T, c="0.6", s=1, linewidths=0)
            if hand is not None:
                ax.scatter(*hand.T, c="tab:orange", s=1, linewidths=0)
            both = np.concatenate([object_points] + ([hand] if hand is not None else []))
            ax.set_box_aspect(np.ptp(both, axis=0) + 1e-6)
            ax.view_init(elev=25, azim=-60)
            ax.set_axis_off()
            ax.set_title(caption, fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path)
    plt.close(fig)
