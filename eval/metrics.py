"""Distances between a ground-truth body surface and an estimated one, in the frame's pose or unposed.

Everything is in metres inside; summaries (`ErrorStats`) are in millimetres.
"Forward" is ground truth to estimate (per ground-truth vertex, the protocol's
number), "reverse" is estimate to ground truth, "symmetric" weighs both
directions equally. Unposed errors compare the two surfaces in the zero pose:
each posed mesh is unposed with its per-vertex skinning transforms (N, 3, 4).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from toolkit.body.lbs import pose_body, unpose_points
from toolkit.body.model import BodyModel
from toolkit.geometry import MeshQuery

MM_PER_M = 1000.0
REPORT_PARTS = {"head": ("head",), "hands": ("hands",), "feet": ("feet",), "arms": ("upper_arms", "forearms"),
                "legs": ("thighs", "calves"), "torso": ("torso",)}


@dataclass(frozen=True)
class ErrorStats:
    """Summary of a set of distances in millimetres; n is the number of distances."""

    mean: float
    median: float
    rms: float
    p95: float
    max: float
    n: int

    def as_dict(self) -> dict:
        """Plain dict for JSON."""
        return asdict(self)


def weighted_quantile(x: np.ndarray, w: np.ndarray, q) -> np.ndarray:
    """Quantiles q (float or (Q,) in [0, 1]) of values x (P,) with non-negative weights w (P,); interpolated like
    np.quantile, which it matches for equal weights."""
    order = np.argsort(x)
    xs, ws = x[order], w[order]
    cw = np.cumsum(ws)
    span = cw[-1] - ws[-1]
    pos = (cw - ws) / span if span > 0 else np.zeros_like(cw)
    return np.interp(q, pos, xs)


def error_stats(dist: np.ndarray, weights: np.ndarray | None = None) -> ErrorStats:
    """Summary in mm of distances dist (P,) in metres, optionally weighted by weights (P,); NaN summary if empty."""
    d = np.asarray(dist, dtype=np.float64).reshape(-1) * MM_PER_M
    if d.size == 0:
        nan = float("nan")
        return ErrorStats(nan, nan, nan, nan, nan, 0)
    w = np.ones_like(d) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    w = w / w.sum()
    median, p95 = weighted_quantile(d, w, [0.5, 0.95])
    return ErrorStats(mean=float(w @ d), median=float(median), rms=float(np.sqrt(w @ d**2)), p95=float(p95),
                      max=float(d.max()), n=int(d.size))


def point_to_surface(points: np.ndarray, V: np.ndarray, F: np.ndarray,
                     query: MeshQuery | None = None) -> np.ndarray:
    """Distance (P,) from each point (P, 3) to the closest point of the mesh V (N, 3), F (M, 3)."""
    query = MeshQuery(V, F) if query is None else query
    return np.asarray(query.closest(np.asarray(points, dtype=np.float64)).dist, dtype=np.float64)


@dataclass
class SurfaceError:
    """Per-vertex distances in metres both ways: gt_to_est (Ng,) per ground-truth vertex, est_to_gt (Ne,) per estimate vertex."""

    gt_to_est: np.ndarray
    est_to_gt: np.ndarray

    @property
    def forward(self) -> ErrorStats:
        """Ground truth to estimate (the BUFF protocol's number is its mean)."""
        return error_stats(self.gt_to_est)

    @property
    def reverse(self) -> ErrorStats:
        """Estimate to ground truth."""
        return error_stats(self.est_to_gt)

    @property
    def symmetric(self) -> ErrorStats:
        """Both directions pooled with equal total weight, so its mean is the average of the two means."""
        ng, ne = self.gt_to_est.size, self.est_to_gt.size
        w = np.concatenate([np.full(ng, 0.5 / ng), np.full(ne, 0.5 / ne)])
        return error_stats(np.concatenate([self.gt_to_est, self.est_to_gt]), w)

    def summary(self) -> dict:
        """{'forward': {...}, 'reverse': {...}, 'symmetric': {...}} in mm, for JSON."""
        return {"forward": self.forward.as_dict(), "reverse": self.reverse.as_dict(),
                "symmetric": self.symmetric.as_dict()}


def surface_error(gt_V: np.ndarray, gt_F: np.ndarray, est_V: np.ndarray, est_F: np.ndarray,
                  gt_query: MeshQuery | None = None) -> SurfaceError:
    """Distances both ways between the ground-truth mesh (Ng, 3), (Mg, 3) and the estimate (Ne, 3), (Me, 3), same
    pose and units; gt_query is the ground truth's MeshQuery when already built (one per frame for many methods)."""
    return SurfaceError(gt_to_est=point_to_surface(gt_V, est_V, est_F),
                        est_to_gt=point_to_surface(est_V, gt_V, gt_F, gt_query))


def body_transforms(model: BodyModel, pose: np.ndarray, trans: np.ndarray, beta: np.ndarray | None = None,
                    template: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex skinning transforms (N, 3, 4) of the model posed with pose (J, 3), trans (3,), beta (B,), template (N, 3)."""
    return pose_body(model, pose, trans, beta=beta, template=template).vertex_transforms


def unposed_surface_error(gt_V: np.ndarray, gt_F: np.ndarray, est_V: np.ndarray, est_F: np.ndarray,
                          est_transforms: np.ndarray, gt_transforms: np.ndarray | None = None) -> SurfaceError:
    """Distances both ways in the zero pose: the estimate (Ne, 3) unposed with its skinning transforms (Ne, 3, 4)
    against the ground truth (Ng, 3) unposed with its own (Ng, 3, 4), or taken as it is when gt_transforms is None
    (a body already in the zero pose, such as the subject's minimal body). Pose errors drop out; what a
    free-form template absorbed of them stays."""
    gt_rest = gt_V if gt_transforms is None else unpose_points(gt_V, gt_transforms)
    return surface_error(gt_rest, gt_F, unpose_points(est_V, est_transforms), est_F)


def sequence_mean(frame_means: np.ndarray) -> float:
    """A sequence's number: the mean over its frames (F,) of the per-frame means, ignoring frames without a value (NaN)."""
    v = np.asarray(frame_means, dtype=np.float64)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


def model_part_labels(model: BodyModel) -> np.ndarray:
    """Index into REPORT_PARTS (N,) of every vertex of a body model, from its semantic groups."""
    from toolkit.body.parts import semantic_groups

    groups = semantic_groups(model)
    labels = np.full(model.n_vertices, -1, dtype=np.int64)
    for k, names in enumerate(REPORT_PARTS.values()):
        labels[np.logical_or.reduce([groups[n] for n in names])] = k
    return labels


def part_labels_by_nearest(V: np.ndarray, labelled_V: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Part labels (N,) of points V (N, 3): those of their nearest vertex of a labelled mesh (M, 3), (M,)."""
    from toolkit.geometry import PointIndex

    return labels[PointIndex(labelled_V).nearest(V)[1]]


def part_means(dist: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Mean distance in mm per part of REPORT_PARTS (NaN for a part without points) of distances dist (N,)
    in metres with part labels (N,)."""
    return {name: float(dist[labels == k].mean() * MM_PER_M) if np.any(labels == k) else float("nan")
            for k, name in enumerate(REPORT_PARTS)}
