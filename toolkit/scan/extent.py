"""The robust extent of a scan: which points are near the person at all (median centre, median radius).

Computed in float64 from medians, so a handful of points at 1e15 or 1e20 (or up to
half the points anywhere) cannot move it; it runs before any geometry (KD-trees,
normals, unit inference) sees the points.
"""

from __future__ import annotations

import numpy as np

# Points farther from the median point than this many median radii are never part of a person scan
# (a standing person's farthest points lie at 2-3 median radii, a floor around the feet at 3-4): they
# are left out of unit inference and normal estimation at read time; cleaning removes points beyond
# the data spec's `cleaning.far_outlier_factor`.
GUARD_FACTOR = 20.0


def within_extent(points: np.ndarray, factor: float = GUARD_FACTOR) -> np.ndarray:
    """(P,) bool: finite points (P, 3) within `factor` median radii of the median point (any units)."""
    points = np.asarray(points, dtype=np.float64)
    finite = np.isfinite(points).all(axis=1)
    out = np.zeros(len(points), dtype=bool)
    if not finite.any():
        return out
    p = points[finite]
    centre = np.median(p, axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        r = np.linalg.norm(p - centre, axis=1)
    radius = np.median(r)
    out[finite] = r <= factor * radius if radius > 0 else r <= 0
    return out
