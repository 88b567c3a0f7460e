"""Per-frame skin/garment segmentation: an MRF on the registered template, labels carried to scan points.

Unary of template vertex i and label s: the sum over the scan points whose
nearest template vertex is i (B_i) of their colour cost -log P(s | colour),
scaled by N / P (template vertices over scan points) so that the weights keep
their meaning whatever the scan's density, plus the semantic prior eps_i(s).
Pairwise: Potts with weight `pairwise` on every template mesh edge.
Labels: 0 skin, 1 upper garment, 2 lower garment, 3 further garments.

Scan points take the label of their nearest template vertex (`refine_k` = 1,
the published method). With `refine_k` = k > 1 a point near a label boundary
may instead take another label found among its k nearest template vertices
when its own colour favours it by more than `refine_margin` nats: the MRF
decides which labels are possible locally, the colour places the boundary
between them at scan resolution rather than template resolution.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from toolkit.geometry import PointIndex, mesh_edges
from toolkit.segment.appearance import UPPER, Appearance
from toolkit.segment.mrf import MRFResult, alpha_expansion

log = logging.getLogger(__name__)

CLOTH = UPPER


class Segmentation(NamedTuple):
    """vertex_labels (N,) int64 per template vertex; point_labels (P,) int64 per scan point."""

    vertex_labels: np.ndarray
    point_labels: np.ndarray


@dataclass
class FrameData:
    """What the MRF needs from one scan: valid (P,) bool points used, costs (Q, C) per used point and
    class of `appearance.classes`, knn (Q, k) nearest template vertices of each used point (nearest first)."""

    valid: np.ndarray
    costs: np.ndarray
    knn: np.ndarray


def vertex_unary(point_costs: np.ndarray, nearest: np.ndarray, n_vertices: int) -> np.ndarray:
    """Summed costs (N, C) over each vertex's scan points, from point_costs (P, C) and nearest (P,) vertex ids."""
    return np.stack([np.bincount(nearest, point_costs[:, c], minlength=n_vertices)
                     for c in range(point_costs.shape[1])], 1)


def frame_data(scan, template_vertices: np.ndarray, appearance: Appearance, k: int = 1) -> FrameData:
    """Colour costs and nearest template vertices of the scan's points with finite position and colour."""
    valid = np.isfinite(scan.points).all(1) & np.isfinite(scan.colors).all(1)
    _, knn = PointIndex(template_vertices).nearest(scan.points[valid], k=max(int(k), 1))
    return FrameData(valid, appearance.class_costs(scan.colors[valid]), knn.reshape(knn.shape[0], -1))


def frame_unary(data: FrameData, n_vertices: int, prior_costs: np.ndarray | None,
                classes: np.ndarray) -> np.ndarray:
    """MRF unary (N, C) over `classes` from a frame's point costs and the prior (N, 4) or None."""
    unary = vertex_unary(data.costs, data.knn[:, 0], n_vertices) * (n_vertices / max(data.costs.shape[0], 1))
    if prior_costs is not None:
        unary += prior_costs[:, classes]
    return unary


def solve_labels(unary: np.ndarray, edges: np.ndarray, pairwise: float) -> MRFResult:
    """Alpha expansion of the Potts MRF with unary (N, C) on mesh edges (E, 2); labels index the unary's columns."""
    t0 = time.perf_counter()
    result = alpha_expansion(unary, edges, pairwise)
    log.debug("MRF: %d moves, %d sweeps, energy %.6g, %.3f s", result.n_moves, result.n_sweeps, result.energy,
              time.perf_counter() - t0)
    return result


def point_labels_from(data: FrameData, column: np.ndarray, k: int, margin: float) -> np.ndarray:
    """Column index (Q,) per used point: its nearest vertex's MRF column, or, with k > 1, the column among
    its k nearest vertices' that its own colour favours by more than `margin` nats."""
    cand = column[data.knn[:, :max(int(k), 1)]]
    cost = np.take_along_axis(data.costs, cand, axis=1)
    cost[:, 1:] += margin
    return cand[np.arange(cand.shape[0]), np.argmin(cost, axis=1)]


def segment_frame(scan, template_vertices: np.ndarray, faces: np.ndarray, appearance: Appearance | None,
                  prior_costs: np.ndarray | None, spec: dict, all_cloth: bool = False,
                  edges: np.ndarray | None = None) -> Segmentation:
    """Label the template vertices (N, 3) registered on `scan` and the scan's points.

    faces (F, 3) template triangles; prior_costs (N, 4) from
    `toolkit.segment.prior.semantic_prior` or None (no prior); spec: the data
    spec's `segmentation` section; edges (E, 2) the mesh edges when already
    known. A scan without colours, or all_cloth=True, labels everything cloth
    (1); a missing colour is warned about, not an error (INRIA data). Points
    with a non-finite position or colour take no part and are labelled cloth.
    """
    n = template_vertices.shape[0]
    P = scan.points.shape[0]
    if all_cloth or scan.colors is None or appearance is None:
        if not all_cloth:
            log.warning("%s: no colours (or no appearance model); labelling every point cloth", scan.path)
        return Segmentation(np.full(n, CLOTH, np.int64), np.full(P, CLOTH, np.int64))
    data = frame_data(scan, template_vertices, appearance, int(spec["refine_k"]))
    unary = frame_unary(data, n, prior_costs, appearance.classes)
    result = solve_labels(unary, mesh_edges(faces) if edges is None else edges, float(spec["pairwise"]))
    columns = point_labels_from(data, result.labels, int(spec["refine_k"]), float(spec["refine_margin"]))
    point_labels = np.full(P, CLOTH, np.int64)
    point_labels[data.valid] = appearance.classes[columns]
    return Segmentation(appearance.classes[result.labels], point_labels)
