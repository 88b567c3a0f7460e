"""How well a registered frame explains its scan, and which frames of a sequence are much worse than
their neighbours.

A frame's measures (`frame_quality`), from the scan (metres) and the fitted mesh:

- `unexplained`: the share of scan points (an evenly strided subset of at most `quality_points`) farther from
  the fitted surface than `skin_far_m` (skin points) or `cloth_far_m` (cloth points, which may stand
  off the body);
- `uncovered`: the share of fitted vertices farther than `cloth_far_m` from every scan point (a limb
  placed where the scan has none; holes of the scan, under the arms, between the legs, stay nearer);
- `energy`: the fit's total objective value (comparable between fits of the same scan only, and
  against the sequence median as a coarse check).

`score` (unexplained + uncovered) is what `outliers` compares: a frame is flagged when its score
exceeds `ratio` x the smaller of the median of its neighbours (the `window` frames either side) and
the sequence median, and `floor` in absolute terms. Thresholds come from the data spec's `quality:`
mapping (`tracking:`).
"""

from __future__ import annotations

import numpy as np


def frame_quality(points: np.ndarray, is_skin: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                  energy: float, settings: dict) -> dict:
    """The quality measures of one fit: scan points (P, 3) with skin flags is_skin (P,) bool, the fitted
    mesh vertices (N, 3), faces (F, 3), its total energy; {unexplained, uncovered, energy, score}."""
    from toolkit.geometry import MeshQuery, PointIndex

    stride = max(1, int(np.ceil(len(points) / int(settings["quality_points"]))))
    pts, skin = points[::stride], np.asarray(is_skin, dtype=bool)[::stride]
    dist = MeshQuery(vertices, faces).closest(pts).dist
    limit = np.where(skin, float(settings["skin_far_m"]), float(settings["cloth_far_m"]))
    unexplained = float(np.mean(dist > limit))
    uncovered = float(np.mean(PointIndex(pts).nearest(vertices)[0] > float(settings["cloth_far_m"])))
    return {"unexplained": unexplained, "uncovered": uncovered, "energy": float(energy),
            "score": unexplained + uncovered}


def neighbour_median(values: np.ndarray, window: int) -> np.ndarray:
    """(F,) median of values (F,) over the `window` entries either side of each one, itself excluded
    (NaN entries ignored; NaN where no neighbour has a value)."""
    values = np.asarray(values, dtype=np.float64)
    n, w = len(values), int(window)
    padded = np.concatenate([np.full(w, np.nan), values, np.full(w, np.nan)])
    rows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1).copy()
    rows[:, w] = np.nan
    out = np.full(n, np.nan)
    has = np.isfinite(rows).any(axis=1)
    out[has] = np.nanmedian(rows[has], axis=1)
    return out


def outliers(scores: np.ndarray, settings: dict) -> np.ndarray:
    """(F,) bool: the frames (scores (F,) in sequence order, NaN = not fitted) much worse than their
    neighbours and the sequence: score > floor and score > ratio x min(neighbour median, sequence median)."""
    scores = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(scores)
    if not ok.any():
        return np.zeros(len(scores), dtype=bool)
    reference = np.fmin(neighbour_median(scores, int(settings["window"])), np.median(scores[ok]))
    with np.errstate(invalid="ignore"):
        return ok & (scores > float(settings["floor"])) & (scores > float(settings["ratio"]) * reference)
