"""Skin without colour: skin/cloth of untextured scans from geometry and time.

Each frame's registered body (registered with every point cloth, so it stays
inside the clothing) tells how tightly the scan hugs it: a scan point's gap
is its distance to that body's surface; skin lies on the body (gap about the
scanner noise), wide clothing stands off it. A point's skin probability is
logistic in its gap, p = 1 / (1 + exp((gap - hug_m) / hug_scale_m)).

Over the sequence, per template vertex (one topology for every frame):
`hug` is the mean over sampled frames of its points' skin probability, and
`slide` the standard deviation over frames of its mean gap (cloth swings and
slides over the body, skin does not), so a region that hugs only now and then
is not skin.

MRF unary of vertex i, labels (skin, cloth), in nats:
- frame: sum over the vertex's scan points B_i of -log p / -log (1 - p)
  (capped), scaled by N / P as in the colour model;
- sequence: `sequence_weight` x (-log hug_i / -log (1 - hug_i)), plus
  (slide_i / slide_m)^2 on skin;
- the semantic body prior (toolkit.segment.prior; cloth takes the cheaper of
  the garment labels) and `skin_bias` on skin, so only sure skin is skin.
Potts pairwise on the template mesh edges as for colour. A scan point is skin
when its nearest vertex is and its own gap is below `gap_max_m`. The
confidence of a point is the logistic of its vertex's unary margin, cloth
cost minus skin cost (P(skin)).

Settings: the data spec's `segmentation.geometric` section (defaults in the
schema), `segmentation.pairwise` and `point_cost_cap`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.io_atomic import write_npz
from toolkit.segment.appearance import SKIN, UPPER

CLOTH = UPPER


@dataclass
class SequenceGeometry:
    """Per template vertex over sampled frames: hug (N,) mean skin probability of its scan points (NaN
    where no frame had a point), slide (N,) standard deviation of its mean gap in metres (0 where fewer
    than two frames had points), frames the frame numbers used."""

    hug: np.ndarray
    slide: np.ndarray
    frames: np.ndarray

    def save(self, path: str | Path) -> None:
        write_npz(path, hug=self.hug, slide=self.slide, frames=self.frames)

    @classmethod
    def load(cls, path: str | Path) -> "SequenceGeometry":
        with np.load(path) as z:
            return cls(z["hug"], z["slide"], z["frames"])


def point_gaps(points: np.ndarray, body_vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distances (P,) in metres of scan points (P, 3) to the registered body surface (N, 3), (F, 3)."""
    from toolkit.geometry import MeshQuery

    return MeshQuery(body_vertices, faces).closest(points).dist


def skin_probability(gaps: np.ndarray, geo: dict) -> np.ndarray:
    """P(skin) (P,) of points from their gaps (P,): logistic, 0.5 at hug_m, width hug_scale_m."""
    z = np.clip((gaps - float(geo["hug_m"])) / float(geo["hug_scale_m"]), -50.0, 50.0)
    return 1.0 / (1.0 + np.exp(z))


def vertex_mean(values: np.ndarray, nearest: np.ndarray, n_vertices: int) -> np.ndarray:
    """Mean (N,) of point values (P,) over each vertex's points nearest (P,); NaN where a vertex has none."""
    count = np.bincount(nearest, minlength=n_vertices)
    total = np.bincount(nearest, values, minlength=n_vertices)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


@dataclass
class FrameGeometry:
    """One frame's scan against its registered body: valid (P,) bool finite points, gaps (Q,) of the valid
    points in metres, p_skin (Q,) their skin probability, nearest (Q,) their nearest template vertex."""

    valid: np.ndarray
    gaps: np.ndarray
    p_skin: np.ndarray
    nearest: np.ndarray


def frame_geometry(points: np.ndarray, body_vertices: np.ndarray, faces: np.ndarray, geo: dict) -> FrameGeometry:
    """Gaps, skin probabilities and nearest template vertices of a scan's points (P, 3)."""
    from toolkit.geometry import PointIndex

    valid = np.isfinite(points).all(1)
    q = points[valid]
    gaps = point_gaps(q, body_vertices, faces)
    _, nearest = PointIndex(body_vertices).nearest(q)
    return FrameGeometry(valid, gaps, skin_probability(gaps, geo), nearest.reshape(-1))


def combine_frames(frames: list[FrameGeometry], frame_numbers: list[int], n_vertices: int) -> SequenceGeometry:
    """Hug and slide per template vertex from several frames' geometry."""
    hug = np.stack([vertex_mean(f.p_skin, f.nearest, n_vertices) for f in frames])
    gap = np.stack([vertex_mean(f.gaps, f.nearest, n_vertices) for f in frames])
    seen = np.isfinite(gap)
    count = seen.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_hug = np.where(seen, hug, 0.0).sum(0) / count
        mean_gap = np.where(seen, gap, 0.0).sum(0) / count
        var = np.where(seen, (gap - mean_gap) ** 2, 0.0).sum(0) / count
    slide = np.where(count > 1, np.sqrt(var), 0.0)
    return SequenceGeometry(np.where(count > 0, mean_hug, np.nan), slide, np.asarray(frame_numbers, dtype=np.int64))


def _log_costs(p: np.ndarray, cap: float) -> np.ndarray:
    """(Q, 2) costs -log p, -log (1 - p), capped."""
    eps = np.exp(-cap)
    p = np.clip(p, eps, 1.0 - eps)
    return np.minimum(np.column_stack([-np.log(p), -np.log1p(-p)]), cap)


def geometric_unary(frame: FrameGeometry, seq: SequenceGeometry | None, prior_costs: np.ndarray | None,
                    n_vertices: int, geo: dict, cap: float) -> np.ndarray:
    """MRF unary (N, 2) over (skin, cloth) of the template vertices for one frame (see the module doc)."""
    point = _log_costs(frame.p_skin, cap)
    unary = np.stack([np.bincount(frame.nearest, point[:, c], minlength=n_vertices) for c in range(2)], 1)
    unary *= n_vertices / max(len(frame.nearest), 1)
    if seq is not None:
        known = np.isfinite(seq.hug)
        unary[known] += float(geo["sequence_weight"]) * _log_costs(seq.hug[known], cap)
        unary[:, 0] += (seq.slide / float(geo["slide_m"])) ** 2
    if prior_costs is not None:
        unary[:, 0] += prior_costs[:, SKIN]
        unary[:, 1] += prior_costs[:, 1:3].min(axis=1)
    unary[:, 0] += float(geo["skin_bias"])
    return unary


def label_points(frame: FrameGeometry, vertex_labels: np.ndarray, n_points: int, geo: dict) -> np.ndarray:
    """Labels (P,) of all scan points: skin where the nearest vertex is skin and the point's gap is below
    gap_max_m, cloth otherwise (invalid points too)."""
    skin = (vertex_labels[frame.nearest] == SKIN) & (frame.gaps < float(geo["gap_max_m"]))
    out = np.full(n_points, CLOTH, np.int64)
    out[frame.valid] = np.where(skin, SKIN, CLOTH)
    return out


def point_confidence(frame: FrameGeometry, unary: np.ndarray, n_points: int) -> np.ndarray:
    """P(skin) (P,) per scan point from its nearest vertex's unary margin (0 for invalid points)."""
    margin = np.clip(unary[:, 1] - unary[:, 0], -50.0, 50.0)
    out = np.zeros(n_points)
    out[frame.valid] = (1.0 / (1.0 + np.exp(-margin)))[frame.nearest]
    return out


def segment_geometric(scan, body_vertices: np.ndarray, faces: np.ndarray, seq: SequenceGeometry | None,
                      prior_costs: np.ndarray | None, spec: dict, edges: np.ndarray):
    """Skin/cloth labels of an untextured scan on its registered body (N, 3), faces (F, 3), from the
    sequence's hug and slide (or None), the prior (N, 4) or None, the data spec's `segmentation`
    section and the mesh edges (E, 2): (Segmentation, confidence (P,) P(skin) per scan point)."""
    from toolkit.segment.frame import Segmentation, solve_labels

    geo = spec["geometric"]
    frame = frame_geometry(scan.points, body_vertices, faces, geo)
    n, n_points = body_vertices.shape[0], scan.points.shape[0]
    unary = geometric_unary(frame, seq, prior_costs, n, geo, float(spec["point_cost_cap"]))
    result = solve_labels(unary, edges, float(spec["pairwise"]))
    vertex_labels = np.where(result.labels == 0, SKIN, CLOTH).astype(np.int64)
    return (Segmentation(vertex_labels, label_points(frame, vertex_labels, n_points, geo)),
            point_confidence(frame, unary, n_points))
