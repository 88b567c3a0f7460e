"""Given landmarks over time: the INRIA protocol's per-frame joints, smoothed along the sequence.

Landmarks (mocap joints) are noisy frame by frame while the body moves smoothly, and under wide
clothing they are most of what holds the hidden limbs; a locally linear fit over neighbouring frames
with Gaussian weights (scale `initialisation.smooth_s` seconds of the data spec, 0 = as given) removes
the jitter. Locally linear, not a weighted mean: at the ends of the sequence and beside gaps the
neighbours lie on one side only, and their mean lags behind a moving joint (a foot at 1.5 m/s by some
2 cm at 25 ms) while the line through them does not. Unknown entries (NaN) take no part and stay
unknown where no neighbour knows them.
"""

from __future__ import annotations

import numpy as np


def smooth_landmarks(positions: np.ndarray, times: np.ndarray, sigma_s: float) -> np.ndarray:
    """Landmarks (F, J, 3) smoothed over frames: per frame and joint, the value at its time of the line
    fitted by least squares to the known neighbours with Gaussian weights of their times (F,) in seconds,
    scale sigma_s (0: a copy); the weighted mean where the neighbours' times do not fix a line (one frame);
    NaN where no frame within 3 sigma_s knows the joint."""
    positions = np.asarray(positions, dtype=np.float64)
    if sigma_s <= 0 or positions.shape[0] < 2:
        return positions.copy()
    t = np.asarray(times, dtype=np.float64)
    dt = (t[None, :] - t[:, None]) / sigma_s  # (F, G): neighbour g's time from frame f's, in sigmas
    w = np.where(np.abs(dt) <= 3.0, np.exp(-0.5 * dt * dt), 0.0)
    known = np.isfinite(positions).all(axis=2)  # (G, J)
    p = np.where(known[..., None], positions, 0.0)
    kw = known.astype(np.float64)
    s0, s1, s2 = w @ kw, (w * dt) @ kw, (w * dt * dt) @ kw  # (F, J) weighted moments of the times
    m0 = np.einsum("fg,gjc->fjc", w, p)
    m1 = np.einsum("fg,gjc->fjc", w * dt, p)
    det = s0 * s2 - s1 * s1
    line = det > 1e-9 * np.maximum(s0 * s0, 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = m0 / s0[..., None]
        fitted = (s2[..., None] * m0 - s1[..., None] * m1) / det[..., None]
        out = np.where(line[..., None], fitted, mean)
    return np.where(s0[..., None] > 0, out, np.nan)


def sequence_landmarks(seq, spec: dict) -> np.ndarray | None:
    """The sequence's given joints (F, 24, 3) metres (init_joints.npz), smoothed over time by the spec's
    `initialisation.smooth_s`; None when the sequence has none."""
    joints = seq.init_joints()
    if joints is None:
        return None
    times = np.array([seq.time(f) for f in seq.frames])
    return smooth_landmarks(joints, times, float(spec["initialisation"]["smooth_s"]))
