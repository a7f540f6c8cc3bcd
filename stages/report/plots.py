"""The page's plots, drawn with matplotlib's object API (no pyplot state) into PNGs beside the page.

Every plot draws upstream numbers as they are; a value the artifact lacks is left out of the plot (a bar
chart marks its place "n/m"; the table beside it says "not measured"), never drawn as zero.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from schemas.report import FIGURES, SHEETS

WIDTH_IN = 7.5      # a plot's width: within a laptop screen at the page's dpi


class Figures:
    """Writes the page's figures under figures/ (and the sheets it links to under sheets/) and returns
    their paths relative to the page."""

    def __init__(self, out: Path, dpi: int):
        self.out = out
        self.folder = out / FIGURES
        self.folder.mkdir(parents=True, exist_ok=True)
        self.dpi = dpi
        self.written = 0

    def save(self, name: str, figure) -> str:
        figure.savefig(self.folder / f"{name}.png", dpi=self.dpi, bbox_inches="tight")
        self.written += 1
        return f"{FIGURES}/{name}.png"

    def copy(self, source: Path, name: str) -> str | None:
        """An upstream stage's own figure (a preview, its confusion matrix), when it wrote it."""
        if not source.is_file():
            return None
        shutil.copyfile(source, self.folder / f"{name}.png")
        self.written += 1
        return f"{FIGURES}/{name}.png"

    def copy_sheet(self, sheet: Path, name: str) -> str:
        """A validation sheet, beside the page so that its link works wherever the page is copied."""
        (self.out / SHEETS).mkdir(exist_ok=True)
        shutil.copyfile(sheet, self.out / SHEETS / name)
        return f"{SHEETS}/{name}"


def new_figure(height_in: float, columns: int = 1, rows: int = 1, width_in: float = WIDTH_IN):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    return figure, figure.subplots(rows, columns, squeeze=False)


def heatmap(matrix: np.ndarray, rows: tuple[str, list[str]], columns: tuple[str, list[str]], colorbar: str,
            title: str):
    """Counts as colours, each cell written in it; rows and columns: (axis name, labels)."""
    (row_name, row_labels), (column_name, column_labels) = rows, columns
    figure, axes = new_figure(0.32 * len(row_labels) + 1.8)
    ax = axes[0, 0]
    shown = ax.imshow(matrix, cmap="Blues", aspect="auto")
    ax.set_xticks(range(len(column_labels)), column_labels, rotation=40, ha="right")
    ax.set_yticks(range(len(row_labels)), row_labels)
    top = matrix.max() if matrix.size else 0
    for (i, j), value in np.ndenumerate(matrix):
        if value:
            ax.text(j, i, f"{value:g}", ha="center", va="center", fontsize=7,
                    color="white" if value > 0.6 * top else "black")
    ax.set_xlabel(column_name)
    ax.set_ylabel(row_name)
    figure.colorbar(shown, ax=ax, label=colorbar)
    ax.set_title(title)
    return figure


def bars(ax, labels: list[str], series: dict[str, list[float | None]], ylabel: str, references=None):
    """Grouped bars, one group per label; None leaves a gap. references: {label: value} as dashed lines."""
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(labels))
    for k, (name, values) in enumerate(series.items()):
        offset = (k - (len(series) - 1) / 2) * width
        present = [i for i, v in enumerate(values) if v is not None]
        ax.bar(x[present] + offset, [values[i] for i in present], width, label=name)
        for i in sorted(set(range(len(values))) - set(present)):   # not measured: marked, not drawn as zero
            ax.text(x[i] + offset, 0, "n/m", rotation=90, fontsize=6, ha="center", va="bottom", color="#a33")
    for k, (name, value) in enumerate((references or {}).items()):
        ax.axhline(value, color=f"C{len(series) + k}", linestyle="--", linewidth=1, label=name)
    ax.set_xticks(x, labels, rotation=40, ha="right")
    ax.set_ylabel(ylabel)
    if len(series) + len(references or {}) > 1:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))


def bar_chart(labels: list[str], series: dict[str, list[float | None]], ylabel: str, title: str, references=None):
    figure, axes = new_figure(3.4)
    bars(axes[0, 0], labels, series, ylabel, references)
    axes[0, 0].set_title(title)
    return figure


def bar_panels(labels: list[str], panels: dict[str, list[float | None]], title: str, references=None):
    """One bar panel per metric (its name is the y label) over the same labels, two panels a row;
    references: {metric: value} drawn dashed."""
    rows = (len(panels) + 1) // 2
    figure, axes = new_figure(2.9 * rows, columns=2, rows=rows)
    for ax, (name, values) in zip(axes.flat, panels.items()):
        bars(ax, labels, {name: values}, name)
        if name in (references or {}):
            ax.axhline(references[name], color="C1", linestyle="--", linewidth=1)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    figure.suptitle(title + (" (dashed: the paper's figure, on real data)" if references else ""))
    return figure


def stacked_bars(labels: list[str], stacks: dict[str, list[float]], ylabel: str, title: str):
    figure, axes = new_figure(3.8)
    ax = axes[0, 0]
    bottom = np.zeros(len(labels))
    for name, values in stacks.items():
        ax.bar(labels, values, bottom=bottom, label=name)
        bottom += np.asarray(values, dtype=float)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.tick_params(axis="x", labelrotation=40)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    return figure


def histograms(series: dict[str, tuple[np.ndarray, str]], ylabel: str = "samples"):
    """One panel per (values, x label), log-scaled counts; NaN values (not measured) are left out."""
    figure, axes = new_figure(3.0, columns=len(series))
    for ax, (title, (values, xlabel)) in zip(axes.flat, series.items()):
        values = np.asarray(values, dtype=float)
        values = values[np.isfinite(values)]
        ax.hist(values, bins=40, color="C0")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title} (n = {len(values)})", fontsize=10)
    return figure


def scatter_panels(panels: dict[str, tuple[np.ndarray, np.ndarray]], xlabel: str, ylabel: str, limits):
    """y against x per panel, with the identity line."""
    figure, axes = new_figure(3.0, columns=len(panels))
    for ax, (title, (x, y)) in zip(axes.flat, panels.items()):
        ax.scatter(x, y, s=4, alpha=0.4)
        ax.plot(limits, limits, color="grey", linewidth=1, linestyle="--")
        ax.set_xlim(limits)
        ax.set_ylim(limits)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
    axes[0, 0].set_ylabel(ylabel)
    return figure


def lines(x: list[int], series: dict[str, list[float | None]], xlabel: str, ylabel: str, title: str):
    figure, axes = new_figure(3.0, width_in=5.5)
    ax = axes[0, 0]
    for name, values in series.items():
        present = [i for i, v in enumerate(values) if v is not None]
        ax.plot([x[i] for i in present], [values[i] for i in present], marker="o", label=name)
    ax.set_xticks(x)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    return figure
