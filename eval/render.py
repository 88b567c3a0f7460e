"""Heat maps of per-vertex error on bodies, rendered headless, in the style of the supplementary's Figure 2.

Ground truth (grey) beside each method's body coloured by each vertex's distance
to the ground-truth surface, front and back views, one shared colour bar in mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.plots import plt, save_figure
from toolkit.render import render_mesh, scalar_colors

HEAT_CMAP = "jet"


@dataclass
class HeatPanel:
    """One body to show: title, vertices V (N, 3), faces F (M, 3), per-vertex error (N,) in mm or None (plain grey)."""

    title: str
    V: np.ndarray
    F: np.ndarray
    error_mm: np.ndarray | None


def colour_scale(panels: list[HeatPanel]) -> float:
    """Upper end (mm) of the shared colour bar: the 95th percentile of all shown errors, rounded up to a whole mm."""
    errs = [p.error_mm[np.isfinite(p.error_mm)] for p in panels if p.error_mm is not None]
    errs = np.concatenate(errs) if errs else np.zeros(0)
    return float(max(1.0, np.ceil(np.percentile(errs, 95)))) if errs.size else 1.0


def render_panel(panel: HeatPanel, vmax_mm: float, view, size: int) -> np.ndarray:
    """(H, W, 3) uint8 image of one panel's body, coloured by its error on [0, vmax_mm] when it has one."""
    colors = None if panel.error_mm is None else scalar_colors(panel.error_mm, 0.0, vmax_mm, cmap=HEAT_CMAP)
    return render_mesh(panel.V, panel.F, colors, size=size, view=view)


def crop_to_content(image: np.ndarray, margin: int = 4) -> np.ndarray:
    """The (H, W, 3) uint8 image cut to the box around its non-white pixels, plus a margin."""
    ink = np.any(image < 250, axis=2)
    if not ink.any():
        return image
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    return image[max(rows[0] - margin, 0):rows[-1] + margin + 1, max(cols[0] - margin, 0):cols[-1] + margin + 1]


def heatmap_figure(panels: list[HeatPanel], path: str | Path, vmax_mm: float | None = None,
                   views: tuple = ("front", "back"), size: int = 420, title: str = "") -> Path:
    """Write a PNG with one column per panel and one row per view, and a colour bar 0..vmax_mm (mm)."""
    vmax = colour_scale(panels) if vmax_mm is None else float(vmax_mm)
    fig, axes = plt.subplots(len(views), len(panels), figsize=(1.9 * len(panels) + 0.9, 3.6 * len(views)),
                             squeeze=False, gridspec_kw={"wspace": 0.02, "hspace": 0.04})
    for j, panel in enumerate(panels):
        for i, view in enumerate(views):
            ax = axes[i, j]
            ax.imshow(crop_to_content(render_panel(panel, vmax, view, size)))
            ax.set_axis_off()
            if i == 0:
                mean = "" if panel.error_mm is None else f"\nmean {np.nanmean(panel.error_mm):.2f} mm"
                ax.set_title(panel.title + mean, fontsize=9)
    mappable = plt.cm.ScalarMappable(norm=plt.Normalize(0.0, vmax), cmap=HEAT_CMAP)
    fig.colorbar(mappable, ax=axes.ravel().tolist(), fraction=0.03, pad=0.02,
                 label="distance to the ground-truth surface (mm)")
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
