"""Scan cleaning (bad and far points, duplicates, degenerate faces, floor and turntable, debris) and
uniform downsampling."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from toolkit.errors import UnderclothError
from toolkit.geometry import PointIndex, face_normals, mesh_components
from toolkit.scan.extent import within_extent
from toolkit.scan.io import Scan, read_scan
from toolkit.scan.normals import estimate_point_normals
from toolkit.scan.planes import remove_support_planes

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


def cleaning_settings() -> dict:
    """The `cleaning:` settings of the BUFF data spec (a copy)."""
    from toolkit.specs import load_spec

    return dict(load_spec("buff")["cleaning"])


def _drop(s: Scan, keep: np.ndarray, counts: dict, kind: str, warn: str = "") -> Scan:
    """The scan without the points where keep (P,) bool is False, counted as counts[kind]; warn names
    what they were in a logged warning."""
    counts[kind] = int((~keep).sum())
    if not counts[kind]:
        return s
    if warn:
        log.warning("%s: %d %s dropped", s.path or "scan", counts[kind], warn)
    return s.subset(keep)


def _clean_faces(s: Scan, counts: dict, duplicate_tolerance_m: float) -> Scan:
    """The mesh without degenerate, repeated and duplicate faces and without vertices in no face."""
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
    return s.subset(used, faces=f)


def _remove_debris(s: Scan, counts: dict, min_component_fraction: float) -> Scan:
    """The scan without connected components (mesh or neighbour graph) holding fewer than
    min_component_fraction of its points."""
    if not len(s.points):
        counts.update(debris_components=0, debris_points=0)
        return s
    comp = mesh_components(s.faces, len(s.points))[1] if s.faces is not None else _point_components(s.points)
    sizes = np.bincount(comp)
    small = sizes < min_component_fraction * len(s.points)
    counts["debris_components"] = int(small.sum())
    counts["debris_points"] = int(sizes[small].sum())
    return s.subset(~small[comp]) if counts["debris_points"] else s


def _sample(s: Scan, counts: dict, max_points: int, seed: int) -> Scan:
    """At most max_points points drawn uniformly (a point cloud then); counts["sampled_out"] the rest."""
    counts["sampled_out"] = counts.get("sampled_out", 0) + max(s.n_points - max_points, 0)
    return downsample(s, n=max_points, seed=seed) if s.n_points > max_points else s


def clean_scan(scan: Scan, settings: dict | None = None) -> tuple[Scan, dict[str, int]]:
    """Clean a scan in metres; settings: the data spec's `cleaning:` mapping (None = BUFF spec's).

    In this order, each step counted: non-finite points and far outliers
    (beyond far_outlier_factor median radii of the median point; both with a
    logged warning), duplicate vertices (merged within duplicate_tolerance_m),
    degenerate, repeated and unreferenced faces/vertices, point clouds drawn
    down to max_points, support planes (floor, turntable; planes.py) with
    everything beyond them, floating components holding fewer than
    min_component_fraction of the points (debris, stray points), meshes drawn
    down to max_points; point normals left zero by `read_scan` are then
    estimated on the cleaned points.

    Returns the cleaned scan (source_index follows the kept points; its
    `cleaning` holds the counts) and the counts per kind of removal, also logged.
    """
    s_ = cleaning_settings() if settings is None else settings
    tol, max_points, seed = float(s_["duplicate_tolerance_m"]), int(s_["max_points"]), int(s_["seed"])
    counts = {}
    s = _drop(scan, np.isfinite(scan.points).all(axis=1), counts, "nonfinite_points", "non-finite points")
    s = _drop(s, within_extent(s.points, float(s_["far_outlier_factor"])), counts, "far_outliers",
              "far outliers (beyond the scan's robust extent)")
    first, inverse = unique_rows(np.round(s.points / tol).astype(np.int64))
    counts["duplicate_vertices"] = len(s.points) - len(first)
    if counts["duplicate_vertices"]:
        s = s.subset(first, faces=None if s.faces is None else first[inverse[s.faces]])
    if s.faces is not None:
        s = _clean_faces(s, counts, tol)
    else:
        counts.update(degenerate_faces=0, duplicate_faces=0, unreferenced_vertices=0)
        s = _sample(s, counts, max_points, seed)
    keep, counts["support_planes"] = remove_support_planes(s.points, s_, seed) if len(s.points) > 100 else (
        np.ones(len(s.points), dtype=bool), 0)
    s = _drop(s, keep, counts, "support_plane_points")
    s = _remove_debris(s, counts, float(s_["min_component_fraction"]))
    s = _sample(s, counts, max_points, seed)
    if len(s.points) == 0 or (s.faces is not None and len(s.faces) == 0):
        raise UnderclothError(f"{scan.path or 'scan'}: nothing is left after cleaning ({counts}); "
                              "the file holds no usable surface")
    missing = np.linalg.norm(s.normals, axis=1) == 0
    if missing.any():
        s = replace(s, normals=np.where(missing[:, None], estimate_point_normals(s.points), s.normals))
    removed = {k: v for k, v in counts.items() if v}
    log.info("%s: cleaned, %d of %d points kept%s", scan.path or "scan", len(s.points), len(scan.points),
             (": removed " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in removed.items())) if removed else "")
    return replace(s, cleaning=counts), counts


def read_clean_scan(path, units: str | None = None, settings: dict | None = None) -> tuple[Scan, dict[str, int]]:
    """`read_scan` then `clean_scan` (settings: the data spec's `cleaning:`), point normals estimated
    once, after cleaning: the cleaned scan and the removal counts."""
    return clean_scan(read_scan(path, units, estimate_normals=False), settings)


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
