"""Figures of the evaluation as PNG (matplotlib, Agg backend, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from eval.buff import SequenceErrors, Table  # noqa: E402
from toolkit.io_atomic import atomic_path  # noqa: E402

DIRECTION_NAMES = {"forward": "ground truth to estimate", "reverse": "estimate to ground truth",
                   "symmetric": "both ways"}


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a figure to PNG atomically and close it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def _finish(fig, ax, path, xlabel: str, ylabel: str, title: str) -> Path:
    """Label, grid and legend a line plot's axes (the legend beside them, where it hides no line), then
    save it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    return save_figure(fig, path)


def plot_frame_errors(records: list[SequenceErrors], path: str | Path, title: str = "",
                      direction: str = "forward") -> Path:
    """Per-frame mean error (mm) against frame number, one line per method of one sequence through the frames it
    has a body for (markers on each when there are few)."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for r in records:
        y = r.frame_values(direction)
        ok = np.isfinite(y)
        ax.plot(np.asarray(r.frames)[ok], y[ok], marker="o" if ok.sum() < 40 else None, ms=3,
                label=f"{r.method} ({r.mean(direction):.2f} mm)")
    ax.set_ylim(bottom=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return _finish(fig, ax, path, "frame", f"mean distance, {DIRECTION_NAMES[direction]} (mm)", title)


def plot_landmark_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path, title: str = "") -> Path:
    """Percentage of landmarks with error below d against d (mm), one line per method; curves[method] = (d, share)."""
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, (d, share) in curves.items():
        ax.plot(d, 100.0 * share, label=name)
    ax.set_ylim(0, 100)
    ax.set_xlim(left=0)
    return _finish(fig, ax, path, "d (mm)", "landmarks with error < d (%)", title)


def plot_landmark_frames(series: dict[str, tuple[list[int], np.ndarray]], path: str | Path, title: str = "") -> Path:
    """Per-frame average landmark error (mm) against frame index, one line per method through the frames it
    has an error for (markers on each when there are few); series[method] = (frames, errors)."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, (frames, err) in series.items():
        err = np.asarray(err, dtype=float)
        ok = np.isfinite(err)
        ax.plot(np.asarray(frames)[ok], err[ok], marker="o" if ok.sum() < 40 else None, ms=3,
                label=f"{name} ({err[ok].mean():.1f} mm)" if ok.any() else name)
    ax.set_ylim(bottom=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    return _finish(fig, ax, path, "frame", "average landmark error (mm)", title)


def plot_table_bars(table: Table, path: str | Path, garment_names: dict[str, str] | None = None,
                    action_names: dict[str, str] | None = None) -> Path:
    """Grouped bar chart of Table 1: one panel per motion, a group per subject column plus the average, a bar per method."""
    gn, an = garment_names or {}, action_names or {}
    actions = list(table.blocks)
    methods = list(dict.fromkeys(m for rows in table.blocks.values() for m in rows))
    labels = [f"{s}\n{gn.get(g, g)}" for g, s in table.columns] + ["Avrg."]
    fig, axes = plt.subplots(len(actions), 1, figsize=(max(6, 0.9 * len(labels) * max(1, len(methods)) / 2 + 3),
                                                       2.8 * len(actions)), squeeze=False)
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(labels))
    for ax, action in zip(axes[:, 0], actions):
        for i, m in enumerate(methods):
            if m not in table.blocks[action]:
                continue
            vals = list(table.blocks[action][m]) + [table.average(action, m)]
            ax.bar(x + (i - (len(methods) - 1) / 2) * width, vals, width, label=m)
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_ylabel("mean error (mm)")
        ax.set_title(an.get(action, action.replace("_", " ")), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=min(4, len(methods)), loc="lower left", bbox_to_anchor=(0, 1.12))
    fig.tight_layout()
    return save_figure(fig, path)
