"""E_detail: the cloth's short-scale shape carried onto the body under it.

Far from skin E_fit hardly holds the body (cloth 15-25 mm away is beyond its robust scale), so under a
shirt or trousers the body keeps the shape the model's coefficients give it. The cloth still shows the
body's shape at scales shorter than those over which its gap to the body changes: a belly, a chest, a
buttock or a thigh muscle shows through. E_detail takes that part and no more:

- per body vertex i whose nearest scan point is cloth (the vertices E_fit and E_outside act on) farther than
  solver.detail_skin_m from skin along the body (near a collar, cuff or waistband the gap changes fast and
  E_fit holds the body), the gap g_i: the median over those of its k nearest scan points
  (solver.detail_neighbours) that face its way (solver.normal_min_dot) of their signed distance along the
  vertex's normal;
- the gap's smooth part s (N,): min_s sum_i c_i (s_i - g_i)^2 + sum_edges lam_ij (s_i - s_j)^2, c_i = 1 on
  those vertices and 0 elsewhere, lam_ij = (l / the edge's rest length)^2 with l solver.detail_smooth_m, or
  solver.detail_smooth_part_m on those body parts (the torso under a loose shirt);
- each of them is pulled along its normal by g_i - s_i, l_detail / N (g_i - s_i)^2 (l_detail =
  refine.detail: the refinement's term, fitted to each frame's scan; a fixed target per
  evaluation and recomputed every iteration, like the correspondences), so the body's shape follows the
  cloth's at scales shorter than detail_smooth_m while the gap's mean and slow changes stay free: a loose
  shirt does not pull the body out (a floor under E_fit's weight did).
- on a scan without skin (the all-cloth ablation) with solver.detail_tight_m, the vertices whose smooth gap
  is under it stand for skin (bare skin and tight cuffs, collars and waistbands, where the gap changes
  fast), and those within detail_skin_m of them along the body are left out too (the smooth part then
  taken over the rest).

The fusion mesh has the term too (fusion.detail, on the fusion scan: a few frames unposed into one cloud), so
its shape under cloth follows the cloth's at short scales where the model's shape space cannot (an
out-of-model subject's thighs and torso), and the refinement, with a smaller refine.detail, adds each frame's
(README, "E_detail per body part"); the all-cloth ablation has all_cloth_weights.detail in both.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toolkit.body.model import BodyModel
from toolkit.fit import terms as T
from toolkit.fit.solver import ScalarFactor
from toolkit.geometry import PointIndex, mesh_edges


def graph_edges(model: BodyModel) -> tuple[np.ndarray, np.ndarray]:
    """The model mesh's edges (E, 2) and their rest lengths (E,) (m), cached."""
    if "detail_edges" not in model._cache:
        e = mesh_edges(model.f)
        model._cache["detail_edges"] = (e, np.linalg.norm(model.v_template[e[:, 0]] - model.v_template[e[:, 1]], axis=1))
    return model._cache["detail_edges"]


def normal_gaps(index: PointIndex, point_normals: np.ndarray, vertices: np.ndarray, normals: np.ndarray, k: int,
                min_dot: float) -> tuple[np.ndarray, np.ndarray]:
    """The gaps of vertices (M, 3) with unit normals (M, 3) to indexed points with normals point_normals (P, 3):
    (M,) the median signed distance along the normal (positive: outside) of those of each vertex's k
    nearest points that face its way (normal dot product > min_dot), and (M,) bool whether at least half
    of them do (else the gap is not measured: a foot's sole over the floor, whose nearest points are the
    foot's sides)."""
    _, nb = index.nearest(vertices, k=max(k, 2))
    along = np.einsum("mkc,mc->mk", index.points[nb] - vertices[:, None], normals)
    facing = np.einsum("mkc,mc->mk", point_normals[nb], normals) > min_dot
    ok = 2 * facing.sum(axis=1) >= nb.shape[1]
    gaps = np.zeros(len(vertices))
    gaps[ok] = np.nanmedian(np.where(facing, along, np.nan)[ok], axis=1)
    return gaps, ok


def smooth_part(model: BodyModel, values: np.ndarray, known: np.ndarray, smooth_m: float | np.ndarray) -> np.ndarray:
    """(N,) the smooth field s minimising sum_known (s - values)^2 + sum_edges lam_ij (s_i - s_j)^2 on the model's
    mesh graph, lam_ij = (the larger smooth_m of i and j / the edge's rest length)^2 (smooth_m one scale or (N,)
    per vertex, metres: the same scale on the coarse legs as on the fine face), from values (N,) given where
    known (N,) bool; harmonic elsewhere."""
    e, length = graph_edges(model)
    n = model.n_vertices
    lam = (np.broadcast_to(np.asarray(smooth_m, dtype=np.float64), (n,))[e].max(axis=1) / length) ** 2
    A = sp.coo_matrix((lam, (e[:, 0], e[:, 1])), shape=(n, n))
    A = (A + A.T).tocsr()
    M = sp.diags(known.astype(np.float64) + 1e-9 + np.asarray(A.sum(axis=1)).ravel()) - A
    return ScalarFactor(M).solve(np.where(known, values, 0.0))


def near_tight(obj, smooth: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(N,) bool: on a scan without skin, with solver.detail_tight_m, the vertices within solver.detail_skin_m
    along the body (geodesic) of the measured (N,) bool vertices whose smooth gap smooth (N,) is under it;
    none otherwise."""
    tight_m = obj.s["detail_tight_m"]
    if tight_m is None or obj.any_skin or not (tight := measured & (smooth < tight_m)).any():
        return np.zeros_like(measured)
    return obj.geodesic.distance(tight) <= obj.s["detail_skin_m"]


def detail_term(obj, body, under_cloth: np.ndarray, body_normals: np.ndarray, smooth_m: np.ndarray) -> T.TermLin:
    """E_detail (module docstring) on the posed full body (body.vertices (N, 3), unit normals body_normals
    (N, 3)) for the vertices under_cloth (N,) bool, the gap's smooth part over smooth_m (N,) metres per vertex,
    l_detail = the objective's weights["detail"] over N."""
    s, n = obj.s, obj.model.n_vertices
    gap, ok = np.zeros(n), under_cloth.copy()
    idx = np.flatnonzero(under_cloth)
    if len(idx):
        gap[idx], ok[idx] = normal_gaps(obj.index, obj.scan_normals, body.vertices[idx], body_normals[idx],
                                        int(s["detail_neighbours"]), float(s["normal_min_dot"]))
        smooth = smooth_part(obj.model, gap, ok, smooth_m)
        band = near_tight(obj, smooth, ok)
        if band.any():
            ok &= ~band
            smooth = smooth_part(obj.model, gap, ok, smooth_m)
        gap -= smooth
    idx = np.flatnonzero(ok)
    v, normals, delta = body.vertices[idx], body_normals[idx], gap[idx]
    ww = obj.w["detail"] / n
    return T.vertex_plane_residuals(body, "detail", idx, v + normals * delta[:, None], normals,
                                    np.full(len(idx), np.sqrt(ww) / obj.unit),
                                    ww * float(delta @ delta) / obj.unit**2)
