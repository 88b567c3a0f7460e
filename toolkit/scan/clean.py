"""Scan cleaning (bad points, duplicates, degenerate faces, debris) and uniform downsampling."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from toolkit.errors import UnderclothError
from toolkit.geometry import PointIndex, face_normals, mesh_components
from toolkit.scan.io import Scan

log = logging.getLogger(__name__)


_HASH_MULTIPLIERS = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0x27D4EB2F165667C5],
                             dtype=np.uint64)


def unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First occurrence (U,) of each distinct row of an int array (N, k), sorted by position, and the
    inverse (N,) mapping each row to its representative's position in that list.

    Rows are sorted by one 64-bit hash (a single argsort instead of a k-key lexsort, ~2.4x faster at 100k
    rows); a hash shared by different rows sends the call to the exact lexsort."""
    a = np.ascontiguousarray(a, dtype=np.int64)
    if len(a) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    key = np.zeros(len(a), dtype=np.uint64)
    for j in range(a.shape[1]):
        key = (key ^ a[:, j].view(np.uint64)) * _HASH_MULTIPLIERS[j % len(_HASH_MULTIPLIERS)]
    order = np.argsort(key)
    sorted_key = key[order]
    same_key = sorted_key[1:] == sorted_key[:-1]
    s = a[order]
    if np.any(same_key & (s[1:] != s[:-1]).any(axis=1)):
        return unique_rows_exact(a)
    if not same_key.any():  # the usual case: no duplicates
        return np.arange(len(a)), np.arange(len(a))
    new = np.ones(len(a), dtype=bool)
    new[1:] = ~same_key
    return _first_and_inverse(order, new)


def unique_rows_exact(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """unique_rows by a lexsort over all columns (no hashing)."""
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.ones(len(a), dtype=bool)
    new[1:] = (s[1:] != s[:-1]).any(axis=1)
    return _first_and_inverse(order, new)


def _first_and_inverse(order: np.ndarray, new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """unique_rows' result from a sorting permutation order (N,) that groups equal rows, new (N,) bool
    marking the first sorted row of each group."""
    group = np.cumsum(new) - 1
    first_in_group = np.minimum.reduceat(order, np.flatnonzero(new))
    rank = np.argsort(first_in_group, kind="stable")
    position = np.empty_like(rank)
    position[rank] = np.arange(len(rank))
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = position[group]
    return first_in_group[rank], inverse


def _point_components(points: np.ndarray, k: int = 8, spacing_factor: float = 5.0) -> np.ndarray:
    """(P,) component label of a point cloud: points joined to neighbours closer than
    `spacing_factor` times the median nearest-neighbour spacing."""
    k = min(k, len(points))
    dist, nb = PointIndex(points).nearest(points, k=k)
    if k < 2:
        return np.zeros(len(points), dtype=np.int64)
    radius = spacing_factor * np.median(dist[:, 1])
    rows = np.repeat(np.arange(len(points)), k)
    ok = dist.ravel() <= radius
    graph = sp.coo_matrix((np.ones(ok.sum()), (rows[ok], nb.ravel()[ok])), shape=(len(points),) * 2)
    return connected_components(graph, directed=False)[1]


def clean_scan(scan: Scan, min_component_fraction: float = 0.002,
               duplicate_tolerance_m: float = 1e-6) -> tuple[Scan, dict[str, int]]:
    """Remove non-finite points, duplicate vertices (merged within `duplicate_tolerance_m`),
    degenerate, repeated and unreferenced faces/vertices and floating components holding
    fewer than `min_component_fraction` of the points (scanner debris, far outliers).

    Returns the cleaned scan (source_index follows the kept points) and counts
    per kind of removal, which are also logged.
    """
    counts = {}
    finite = np.isfinite(scan.points).all(axis=1)
    counts["nonfinite_points"] = int((~finite).sum())
    s = scan.subset(finite) if counts["nonfinite_points"] else scan

    first, inverse = unique_rows(np.round(s.points / duplicate_tolerance_m).astype(np.int64))
    counts["duplicate_vertices"] = len(s.points) - len(first)
    if counts["duplicate_vertices"]:
        faces = None if s.faces is None else first[inverse[s.faces]]
        s = s.subset(first, faces=faces)

    if s.faces is not None:
        f = s.faces
        area2 = np.linalg.norm(face_normals(s.points, f, unit=False), axis=1)
        repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
        degenerate = repeated | (area2 <= (1e-3 * duplicate_tolerance_m) ** 2)
        counts["degenerate_faces"] = int(degenerate.sum())
        f = f[~degenerate]
        keep_f, _ = unique_rows(np.sort(f, axis=1))
        counts["duplicate_faces"] = len(f) - len(keep_f)
        f = f[keep_f]
        used = np.zeros(len(s.points), dtype=bool)
        used[f.ravel()] = True
        counts["unreferenced_vertices"] = int((~used).sum())
        s = s.subset(used, faces=f)
        n_comp, comp = mesh_components(s.faces, len(s.points))
    else:
        counts.update(degenerate_faces=0, duplicate_faces=0, unreferenced_vertices=0)
        comp = _point_components(s.points) if len(s.points) else np.zeros(0, np.int64)
    sizes = np.bincount(comp) if len(comp) else np.zeros(0, np.int64)
    small = sizes < min_component_fraction * len(s.points)
    counts["debris_components"] = int(small.sum())
    counts["debris_points"] = int(sizes[small].sum())
    if counts["debris_points"]:
        s = s.subset(~small[comp])
    if len(s.points) == 0 or (s.faces is not None and len(s.faces) == 0):
        raise UnderclothError(f"{scan.path or 'scan'}: nothing is left after cleaning ({counts}); "
                              "the file holds no usable surface")
    removed = {k: v for k, v in counts.items() if v}
    log.info("%s: cleaned, %d of %d points kept%s", scan.path or "scan", len(s.points), len(scan.points),
             (": removed " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in removed.items())) if removed else "")
    return s, counts


def downsample(scan: Scan, n: int | None = None, voxel: float | None = None, seed: int = 0) -> Scan:
    """A uniform subset of the scan's points as a point cloud (faces dropped).

    n: that many points drawn uniformly at random (fixed seed); voxel (metres):
    the point nearest each occupied voxel's centre (spatially uniform density).
    """
    if (n is None) == (voxel is None):
        raise ValueError("downsample needs exactly one of n or voxel")
    if n is not None:
        if n >= scan.n_points:
            return replace(scan.subset(np.arange(scan.n_points)), faces=None)
        idx = np.sort(np.random.default_rng(seed).choice(scan.n_points, size=n, replace=False))
    else:
        cell = np.floor(scan.points / voxel)
        off = np.linalg.norm(scan.points - (cell + 0.5) * voxel, axis=1)
        _, inverse = unique_rows(cell.astype(np.int64))
        order = np.lexsort((off, inverse))
        first = np.ones(len(order), dtype=bool)
        first[1:] = inverse[order][1:] != inverse[order][:-1]
        idx = np.sort(order[first])
    return replace(scan.subset(idx), faces=None)
