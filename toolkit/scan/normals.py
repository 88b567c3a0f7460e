"""Scan normals: from faces or estimated from neighbours, oriented outward (away from the body)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toolkit.geometry import PointIndex, face_normals, mesh_components, vertex_normals
from toolkit.scan.extent import within_extent


def _unit(n: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def _tangential(points: np.ndarray, normals: np.ndarray, nb: np.ndarray, others: np.ndarray | None = None
                ) -> np.ndarray:
    """(P, k) weights in [0, 1] of neighbours nb (P, k) (rows of `others` (Q, 3), default points): 1 in
    the point's tangent plane, 0 beyond 30 degrees off it (neighbours across a thin gap, e.g. arm and
    torso, lie along the normal)."""
    d = (points if others is None else others)[nb] - points[:, None, :]
    norm = np.linalg.norm(d, axis=2)
    along = np.abs(np.einsum("pkc,pc->pk", d, normals)) / np.maximum(norm, 1e-300)
    return np.clip(1.0 - 4.0 * along ** 2, 0.0, 1.0) * (norm > 0)


def orient_mesh_normals(V: np.ndarray, F: np.ndarray, normals: np.ndarray,
                        area_normals: np.ndarray | None = None) -> np.ndarray:
    """Flip vertex normals (N, 3) per connected component so that each component's flux is positive.

    The flux of a component is the sum over its faces of area * dot(face
    normal, face centre - body centre), face normals being the mean of the
    given vertex normals (or `area_normals` (F, 3), area-scaled, when given).
    For a closed surface it is 3x the enclosed volume whatever the centre;
    holes barely change its sign, and an open fragment (a detached hand)
    faces away from the body's median point, which is the outward side.
    """
    n_comp, comp = mesh_components(F, len(V))
    if area_normals is None:
        fn_area = np.linalg.norm(face_normals(V, F, unit=False), axis=1)
        area_normals = _unit(normals[F].sum(axis=1)) * fn_area[:, None]
    centre = np.median(V[np.isfinite(V).all(axis=1)], axis=0)
    flux_f = np.einsum("ij,ij->i", area_normals, V[F].mean(axis=1) - centre)
    flux = np.bincount(comp[F[:, 0]], weights=np.nan_to_num(flux_f), minlength=n_comp)
    sign = np.where(flux < 0, -1.0, 1.0)
    return normals * sign[comp][:, None]


def orient_point_normals(points: np.ndarray, normals: np.ndarray, n_coarse: int = 4000,
                         iterations: int = 30, seed: int = 0) -> np.ndarray:
    """Orient unoriented point normals (P, 3) of a body scan outward; returns (P, 3).

    On a fixed random subsample: a first guess from the offset of each point to
    the centroid of its wide neighbourhood (outward on limbs and torso), spread
    by diffusion over the neighbour graph with weights dot(n_i, n_j), so weakly
    curved and concave places follow their neighbours; each point then takes
    the side its 6 nearest subsample points vote for, each weighted by how
    closely it lies in the point's tangent plane (not across a gap; the
    nearest decides when none does).
    """
    P = len(points)
    rng = np.random.default_rng(seed)
    sub = np.sort(rng.choice(P, size=min(n_coarse, P), replace=False))
    cp, cn = points[sub], normals[sub]
    index = PointIndex(cp)
    _, wide = index.nearest(cp, k=min(48, len(sub)))
    t_wide = _tangential(cp, cn, wide)
    offset = cp - np.einsum("pk,pkc->pc", t_wide, cp[wide]) / np.maximum(t_wide.sum(1), 1e-12)[:, None]
    score = np.einsum("ij,ij->i", cn, offset)
    _, nb = index.nearest(cp, k=min(12, len(sub)))
    rows = np.repeat(np.arange(len(sub)), nb.shape[1])
    w = np.einsum("ij,ij->i", cn[rows], cn[nb.ravel()]) * _tangential(cp, cn, nb).ravel()
    W = sp.csr_matrix((w / nb.shape[1], (rows, nb.ravel())), shape=(len(sub), len(sub)))
    W = 0.5 * (W + W.T)
    f = score / (np.abs(score).max() + 1e-300)
    for _ in range(iterations):
        f = 0.5 * f + 0.5 * (W @ f)
    cn = cn * np.where(f < 0, -1.0, 1.0)[:, None]
    _, near = index.nearest(points, k=min(6, len(sub)))
    agree = np.einsum("pc,pkc->pk", normals, cn[near])
    vote = np.einsum("pk,pk->p", _tangential(points, normals, near, cp), agree) + 1e-6 * agree[:, 0]
    side = np.where(vote < 0, -1.0, 1.0)
    out = normals * side[:, None]
    if np.einsum("ij,ij->", out, points - points.mean(axis=0)) < 0:
        out = -out
    return out


def local_normals(points: np.ndarray, idx: np.ndarray | None = None, k: int = 16) -> np.ndarray:
    """Unit, unoriented normals (Q, 3) of points[idx] (all points when idx is None) from the smallest
    principal axis of their k nearest neighbours among points (P, 3)."""
    points = np.asarray(points, dtype=np.float64)
    queries = points if idx is None else points[idx]
    if len(points) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(queries), 1))
    return pca_normals(points, PointIndex(points).nearest(queries, k=min(k, len(points)))[1])


def pca_normals(points: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """Unit, unoriented normals (Q, 3): the smallest principal axis of each neighbourhood, rows of
    indices nb (Q, k) into points (P, 3)."""
    local = points[nb] - points[nb].mean(axis=1, keepdims=True)
    return _unit(np.linalg.eigh(np.einsum("pki,pkj->pij", local, local))[1][:, :, 0])


def estimate_point_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals (P, 3) of a point cloud from the smallest principal axis of each k-neighbourhood, oriented outward."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(points), 1))
    return orient_point_normals(points, local_normals(points, k=k))


def scan_normals(points: np.ndarray, faces: np.ndarray | None, file_normals: np.ndarray | None,
                 estimate: bool = True) -> np.ndarray:
    """Outward unit normals (P, 3) of a scan: the file's when present, else from faces, else estimated
    (zero rows when not `estimate`: `clean_scan` estimates them on the cleaned points).

    Non-finite points and points far outside the scan's robust extent (extent.within_extent) get
    zero normals and take no part; mesh vertices in no face take the normal of their nearest vertex
    that has one.
    """
    points = np.asarray(points, dtype=np.float64)
    near = within_extent(points)
    out = np.zeros_like(points)
    if not near.any():
        return out
    V = np.where(near[:, None], points, 0.0)
    F = None if faces is None or not len(faces) else faces[near[faces].all(axis=1)]
    if file_normals is not None:
        n = _unit(np.nan_to_num(np.asarray(file_normals, dtype=np.float64))) * near[:, None]
        if F is not None and len(F):
            return orient_mesh_normals(V, F, n)
        if np.einsum("ij,ij->", n[near], points[near] - np.median(points[near], axis=0)) < 0:
            n = -n
        return n
    if F is not None and len(F):
        area_normals = face_normals(V, F, unit=False)
        n = vertex_normals(V, F, area_normals)
        n = orient_mesh_normals(V, F, n, area_normals)
        has = np.linalg.norm(n, axis=1) > 0
        missing = near & ~has
        if missing.any() and has.any():
            _, nearest = PointIndex(points[has]).nearest(points[missing])
            n[missing] = n[has][nearest]
        return n
    if estimate:
        out[near] = estimate_point_normals(points[near])
    return out
