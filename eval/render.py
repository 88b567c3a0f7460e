"""Heat maps of per-vertex error on bodies, rendered headless, in the style of the supplementary's Figure 2.

Ground truth (grey) beside each method's body coloured by each vertex's distance
to the ground-truth surface, front and back views, one shared colour bar in mm.
The scale is fixed by the data spec (`eval.heatmap_max_mm`) so that reports
compare at a glance; distances above it are drawn in the overflow colour.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.plots import plt, save_figure
from toolkit.render import crop_to_content, render_mesh, scalar_colors

HEAT_CMAP = "jet"
OVER_COLOR = (1.0, 0.0, 1.0)


@dataclass
class HeatPanel:
    """One body to show: title, vertices V (N, 3), faces F (M, 3), per-vertex error (N,) in mm or None (plain grey)."""

    title: str
    V: np.ndarray
    F: np.ndarray
    error_mm: np.ndarray | None


def error_scale(errors: list[np.ndarray]) -> float:
    """Upper end (mm) of a shared colour bar: the 95th percentile of all the errors (mm) given, rounded up to a
    whole mm (1 when there are none)."""
    errs = np.concatenate([e[np.isfinite(e)] for e in errors]) if errors else np.zeros(0)
    return float(max(1.0, np.ceil(np.percentile(errs, 95)))) if errs.size else 1.0


def colour_scale(panels: list[HeatPanel]) -> float:
    """error_scale of the panels' errors."""
    return error_scale([p.error_mm for p in panels if p.error_mm is not None])


def render_panel(panel: HeatPanel, vmax_mm: float, view, size: int) -> np.ndarray:
    """(H, W, 3) uint8 image of one panel's body, coloured by its error on [0, vmax_mm] (above: OVER_COLOR) when it
    has one."""
    colors = (None if panel.error_mm is None
              else scalar_colors(panel.error_mm, 0.0, vmax_mm, cmap=HEAT_CMAP, over_color=OVER_COLOR))
    return render_mesh(panel.V, panel.F, colors, size=size, view=view)


def heatmap_figure(panels: list[HeatPanel], path: str | Path, vmax_mm: float | None = None,
                   views: tuple = ("front", "back"), size: int = 420, title: str = "", note: str = "") -> Path:
    """Write a PNG with one column per panel and one row per view, a colour bar 0..vmax_mm (mm) whose end arrow shows
    the overflow colour, and the title and, when given, a note below (what the frame is)."""
    vmax = colour_scale(panels) if vmax_mm is None else float(vmax_mm)
    fig, axes = plt.subplots(len(views), len(panels), figsize=(1.9 * len(panels) + 0.9, 3.6 * len(views)),
                             squeeze=False, gridspec_kw={"wspace": 0.02, "hspace": 0.04})
    for j, panel in enumerate(panels):
        for i, view in enumerate(views):
            ax = axes[i, j]
            ax.imshow(crop_to_content(render_panel(panel, vmax, view, size)))
            ax.set_axis_off()
            if i == 0:
                mean = "" if panel.error_mm is None else f"\nmean {np.nanmean(panel.error_mm):.2f} mm here"
                ax.set_title(panel.title + mean, fontsize=9)
    cmap = plt.get_cmap(HEAT_CMAP).with_extremes(over=OVER_COLOR)
    mappable = plt.cm.ScalarMappable(norm=plt.Normalize(0.0, vmax), cmap=cmap)
    fig.colorbar(mappable, ax=axes.ravel().tolist(), fraction=0.03, pad=0.02, extend="max",
                 label="distance to the ground-truth surface (mm)")
    if title:
        fig.suptitle(title, fontsize=10)
    if note:
        fig.text(0.5, 0.0, note, ha="center", va="top", fontsize=8)
    return save_figure(fig, path)
