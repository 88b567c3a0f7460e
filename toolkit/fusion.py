"""The fusion scan: scan points of sampled frames unposed into the model's zero pose.

Each scan point is carried to the zero pose by the inverse skinning transform
of its nearest vertex of the registered clothed template T_cloth^k (posed with
theta_k), so the union over frames is one dense canonical point cloud of the
clothed person, with labels, normals and colours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.body.lbs import unpose_points
from toolkit.geometry import PointIndex


@dataclass
class FusionScan:
    """Canonical clothed point cloud: points (P, 3) metres, normals (P, 3), labels (P,) int,
    colors (P, 3) in [0, 1] or None, frame (P,) index of the source frame."""

    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    colors: np.ndarray | None
    frame: np.ndarray


def sample_frames(frames: list[int], fps: float, period_s: float) -> list[int]:
    """Frame numbers taken for fusion: one every `period_s` seconds of the sequence (at least one)."""
    frames = sorted(frames)
    if not frames:
        return []
    t = (np.asarray(frames) - frames[0]) / float(fps)
    slot = np.floor(t / period_s + 1e-9).astype(int)
    _, first = np.unique(slot, return_index=True)
    return [frames[i] for i in first]


def unpose_frame(points: np.ndarray, normals: np.ndarray, posed_vertices: np.ndarray,
                 vertex_transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pose positions (P, 3) and unit normals (P, 3) of scan points (P, 3) with normals (P, 3).

    posed_vertices (N, 3) is T_cloth^k in the scan's pose; vertex_transforms (N, 3, 4)
    its per-vertex skinning transforms (rest -> posed).
    """
    _, idx = PointIndex(posed_vertices).nearest(points)
    T = vertex_transforms[idx]
    rest = unpose_points(points, T)
    n = np.einsum("pba,pb->pa", T[:, :, :3], normals)  # normals map by the inverse transpose
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return rest, n


def thin(part: FusionScan, max_points: int, seed: int = 0) -> FusionScan:
    """A uniform random subset of at most max_points of a cloud's points, attributes kept aligned."""
    n = part.points.shape[0]
    if n <= max_points:
        return part
    keep = np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))
    return FusionScan(points=part.points[keep], normals=part.normals[keep], labels=part.labels[keep],
                      colors=None if part.colors is None else part.colors[keep], frame=part.frame[keep])


def merge(parts: list[FusionScan], max_points: int, seed: int = 0) -> FusionScan:
    """Concatenate per-frame unposed clouds and subsample uniformly to at most max_points."""
    colors = None
    if all(p.colors is not None for p in parts):
        colors = np.concatenate([p.colors for p in parts])
    whole = FusionScan(points=np.concatenate([p.points for p in parts]),
                       normals=np.concatenate([p.normals for p in parts]),
                       labels=np.concatenate([p.labels for p in parts]), colors=colors,
                       frame=np.concatenate([p.frame for p in parts]))
    return thin(whole, max_points, seed)
