"""Per-frame skin/garment segmentation: an MRF on the registered template, labels carried to scan points.

Unary of template vertex i and label s: the sum over the scan points whose
nearest template vertex is i (B_i) of their colour cost -log P(s | colour),
scaled by N / P (template vertices over scan points) so that the weights keep
their meaning whatever the scan's density, plus the semantic prior eps_i(s).
Pairwise: Potts with weight `pairwise` on every template mesh edge.
Labels: 0 skin, 1 upper garment, 2 lower garment, 3 further garments.
"""

from __future__ import annotations

import logging
import time
from typing import NamedTuple

import numpy as np

from toolkit.segment.appearance import UPPER, Appearance
from toolkit.segment.mrf import alpha_expansion

log = logging.getLogger(__name__)

CLOTH = UPPER
FRAME_DEFAULTS = {"pairwise": 1.0}


class Segmentation(NamedTuple):
    """vertex_labels (N,) int64 per template vertex; point_labels (P,) int64 per scan point."""

    vertex_labels: np.ndarray
    point_labels: np.ndarray


def vertex_unary(point_costs: np.ndarray, nearest: np.ndarray, n_vertices: int) -> np.ndarray:
    """Summed costs (N, C) over each vertex's scan points, from point_costs (P, C) and nearest (P,) vertex ids."""
    return np.stack([np.bincount(nearest, point_costs[:, c], minlength=n_vertices)
                     for c in range(point_costs.shape[1])], 1)


def frame_unary(colors: np.ndarray, nearest: np.ndarray, n_vertices: int, appearance: Appearance,
                prior_costs: np.ndarray | None) -> np.ndarray:
    """MRF unary (N, C) over `appearance.classes` from scan colours (P, 3) and nearest template vertex (P,)."""
    data = vertex_unary(appearance.class_costs(colors), nearest, n_vertices)
    data *= n_vertices / max(colors.shape[0], 1)
    if prior_costs is not None:
        data += prior_costs[:, appearance.classes]
    return data


def segment_frame(scan, template_vertices: np.ndarray, faces: np.ndarray, appearance: Appearance | None,
                  prior_costs: np.ndarray | None, spec: dict | None = None, all_cloth: bool = False,
                  edges: np.ndarray | None = None) -> Segmentation:
    """Label the template vertices (N, 3) registered on `scan` and the scan's points.

    faces (F, 3) template triangles; prior_costs (N, 4) from
    `toolkit.segment.prior.semantic_prior` or None (no prior); spec: the data
    spec's `segmentation` section; edges (E, 2) the mesh edges when already
    known. A scan without colours, or all_cloth=True, labels everything cloth
    (1); a missing colour is warned about, not an error (INRIA data).
    """
    from toolkit.geometry import PointIndex, mesh_edges

    cfg = {**FRAME_DEFAULTS, **(spec or {})}
    n = template_vertices.shape[0]
    P = scan.points.shape[0]
    if all_cloth or scan.colors is None or appearance is None:
        if not all_cloth:
            log.warning("%s: no colours (or no appearance model); labelling every point cloth", scan.path)
        return Segmentation(np.full(n, CLOTH, np.int64), np.full(P, CLOTH, np.int64))
    _, nearest = PointIndex(template_vertices).nearest(scan.points)
    nearest = np.asarray(nearest, dtype=np.int64).reshape(-1)
    unary = frame_unary(scan.colors, nearest, n, appearance, prior_costs)
    if edges is None:
        edges = mesh_edges(faces)
    t0 = time.perf_counter()
    result = alpha_expansion(unary, edges, float(cfg["pairwise"]))
    log.debug("%s: MRF %d moves, %d sweeps, energy %.4g, %.3f s", scan.path, result.n_moves, result.n_sweeps,
              result.energy, time.perf_counter() - t0)
    vertex_labels = appearance.classes[result.labels]
    return Segmentation(vertex_labels, vertex_labels[nearest])
