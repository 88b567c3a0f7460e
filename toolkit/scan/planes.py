"""Support planes under a person (floor, turntable top): found by RANSAC, removed with what lies beyond.

A plane is a support when many points lie on it with their local normals along
it (a flat surface, not a slice through limbs), the person is on one side of it
(the points off it stand high above it, not a few centimetres like a plane
along the back), that side is up (+Y, within floor_max_tilt_deg: the back of a
person bending forward is a flat surface with the body on one side, but below it),
and few points are on the other side. The points on it and
beyond it are removed, except points near it whose normals lie across it (the
sides of feet and shoes, a hand resting on the floor).
"""

from __future__ import annotations

import numpy as np

from toolkit.geometry import PointIndex
from toolkit.scan.normals import local_normals, pca_normals


def ransac_plane(points: np.ndarray, tol: float, rng: np.random.Generator, up_cos: float = -1.0,
                 hypotheses: int = 400, sample: int = 20000, refinements: int = 3) -> tuple[np.ndarray, float]:
    """The plane (unit normal (3,) towards most of the points, offset d: n.x = d) holding the most of
    points (P, 3): within tol and with their local normal within 30 degrees of the plane's (so a plane
    slanting across two parallel surfaces and the wall between them does not win over either), among
    the planes whose normal has a +Y component of at least up_cos (most points above them).

    Hypotheses are triplets of nearby points (a random point and two of its 24
    nearest in a subsample), so a plane holding 1% of the points is still
    drawn many times; the best is refined by principal axes of its inliers.
    """
    S = points[np.sort(rng.choice(len(points), size=min(sample, len(points)), replace=False))]
    _, nb = PointIndex(S).nearest(S, k=min(24, len(S)))
    s_normals = pca_normals(S, nb)
    seed = rng.integers(len(S), size=hypotheses)
    pick = nb[seed[:, None], rng.integers(1, nb.shape[1], size=(hypotheses, 2))]
    a, b, c = S[seed], S[pick[:, 0]], S[pick[:, 1]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 0
    n = n[ok] / norm[ok, None]
    d = np.einsum("ij,ij->i", n, a[ok])
    side = np.where(np.median(S @ n.T - d, axis=0) < 0, -1.0, 1.0)
    n, d = n * side[:, None], d * side
    aligned = np.abs(s_normals @ n.T) > np.cos(np.radians(30))
    count = ((np.abs(S @ n.T - d) < tol) & aligned).sum(axis=0)
    best = np.argmax(np.where(n[:, 1] >= up_cos, count, -1))
    normal, offset = n[best], d[best]
    for _ in range(refinements):
        inl = S[(np.abs(S @ normal - offset) < tol) & (np.abs(s_normals @ normal) > np.cos(np.radians(30)))]
        if len(inl) < 3:  # no plane faces up
            break
        centre = inl.mean(axis=0)
        refined = np.linalg.eigh(np.cov((inl - centre).T))[1][:, 0]
        normal = refined * np.sign(refined @ normal or 1.0)
        offset = float(normal @ centre)
    return normal, offset


def support_plane(points: np.ndarray, s: dict, rng: np.random.Generator) -> np.ndarray | None:
    """(P,) bool points to remove for the best support plane of points (P, 3) metres, or None when the
    best plane is no support. s: the data spec's `cleaning:` settings."""
    tol, up_cos = float(s["floor_tolerance_m"]), np.cos(np.radians(float(s["floor_max_tilt_deg"])))
    normal, offset = ransac_plane(points, tol, rng, up_cos)
    d = points @ normal - offset
    on = np.abs(d) < tol
    if on.sum() < max(float(s["floor_min_fraction"]) * len(points), 50):
        return None
    if np.median(d[~on]) < 0:
        d, normal = -d, -normal
    if normal[1] < up_cos:
        return None
    above, below = d >= tol, d <= -tol
    if not above.any() or np.median(d[above]) < float(s["floor_min_height_m"]) or below.sum() > above.sum():
        return None
    idx = np.flatnonzero(on)
    across = np.abs(local_normals(points, idx) @ normal) < np.cos(np.radians(45))
    if across.mean() > 0.15:
        return None
    remove = on | below
    remove[idx[across]] = False
    return remove


def remove_support_planes(points: np.ndarray, s: dict, seed: int = 0) -> tuple[np.ndarray, int]:
    """(P,) bool points kept after removing up to s["floor_max_planes"] support planes (floor, then a
    turntable top on it, or the other way round) and the number of planes found."""
    rng = np.random.default_rng(seed)
    keep = np.ones(len(points), dtype=bool)
    planes = 0
    for _ in range(int(s["floor_max_planes"])):
        idx = np.flatnonzero(keep)
        if len(idx) < 100:
            break
        remove = support_plane(points[idx], s, rng)
        if remove is None:
            break
        keep[idx[remove]] = False
        planes += 1
    return keep, planes
