"""Given landmarks over time: the INRIA protocol's per-frame joints, smoothed along the sequence.

Landmarks (mocap joints) are noisy frame by frame while the body moves smoothly, and under wide
clothing they are most of what holds the hidden limbs; a Gaussian average over neighbouring frames
(scale `initialisation.smooth_s` seconds of the data spec, 0 = as given) removes the jitter. Unknown
entries (NaN) take no part and stay unknown where no neighbour knows them.
"""

from __future__ import annotations

import numpy as np


def smooth_landmarks(positions: np.ndarray, times: np.ndarray, sigma_s: float) -> np.ndarray:
    """Landmarks (F, J, 3) averaged over frames with Gaussian weights of their times (F,) in seconds,
    scale sigma_s (0: a copy); entries are NaN where no frame within 3 sigma_s knows them."""
    positions = np.asarray(positions, dtype=np.float64)
    if sigma_s <= 0 or positions.shape[0] < 2:
        return positions.copy()
    t = np.asarray(times, dtype=np.float64)
    dt = (t[:, None] - t[None, :]) / sigma_s
    w = np.where(np.abs(dt) <= 3.0, np.exp(-0.5 * dt * dt), 0.0)  # (F, F)
    known = np.isfinite(positions).all(axis=2)  # (F, J)
    total = np.einsum("fg,gjc->fjc", w, np.where(known[..., None], positions, 0.0))
    weight = w @ known.astype(np.float64)  # (F, J)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight[..., None] > 0, total / weight[..., None], np.nan)


def sequence_landmarks(seq, spec: dict) -> np.ndarray | None:
    """The sequence's given joints (F, 24, 3) metres (init_joints.npz), smoothed over time by the spec's
    `initialisation.smooth_s`; None when the sequence has none."""
    joints = seq.init_joints()
    if joints is None:
        return None
    times = np.array([seq.time(f) for f in seq.frames])
    return smooth_landmarks(joints, times, float(spec["initialisation"]["smooth_s"]))
