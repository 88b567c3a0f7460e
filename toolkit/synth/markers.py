"""Mocap-style markers on the ground-truth body (INRIA-like data): fixed body vertices per subject,
with occlusion gaps (NaN) over time."""

from __future__ import annotations

import numpy as np

from toolkit.synth.motion import J

F_, B_, L_, R_, U_ = (0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0)
_SIDED = (
    ("shoulder_top", "collar", (0.5, 1, 0)), ("upper_arm", "shoulder", (0.4, 0, 1)),
    ("elbow", "elbow", (0, 0, -1)), ("forearm", "elbow", (0.3, 0, 1)), ("wrist", "wrist", (1, 0, 0)),
    ("hand", "hand", (0, 0, 1)), ("pelvis_front", "hip", (0.6, 0.3, 1)), ("thigh", "hip", (1, 0, 0)),
    ("knee", "knee", (0, 0, 1)), ("knee_lateral", "knee", (1, 0, 0)), ("shin", "knee", (0, -0.4, 1)),
    ("ankle", "ankle", (1, 0, 0)), ("heel", "ankle", (0, -0.3, -1)), ("toe", "foot", (0, 0, 1)),
)
_CENTRAL = (
    ("head_front", "head", F_), ("head_back", "head", B_), ("head_top", "head", U_), ("neck_back", "neck", B_),
    ("sternum", "spine3", F_), ("upper_back", "spine3", B_), ("belly", "spine1", F_), ("lower_back", "spine1", B_),
    ("sacrum", "pelvis", (0, 0.3, -1)), ("mid_back", "spine2", B_),
)


def marker_layout() -> list[tuple[str, str, np.ndarray]]:
    """(name, SMPL joint, direction (3,)) of every marker: central ones then left/right pairs."""
    out = [(n, j, np.asarray(d, float)) for n, j, d in _CENTRAL]
    for name, joint, d in _SIDED:
        for side, sign in (("left", 1.0), ("right", -1.0)):
            out.append((f"{side}_{name}", f"{side}_{joint}", np.array([sign * d[0], d[1], d[2]], float)))
    return out


def place_markers(rest: np.ndarray, joints: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker vertex indices (L,) and names (L,): per marker, the vertex of its joint's part (weight
    > 0.3) furthest out from the joint in the marker's direction, near the direction's axis."""
    names, idx = [], []
    for name, joint, d in marker_layout():
        j = J[joint]
        d = d / np.linalg.norm(d)
        rel = rest - joints[j]
        along = rel @ d
        perp = np.linalg.norm(rel - along[:, None] * d, axis=1)
        score = np.where(weights[:, j] > 0.3, along - 0.8 * perp, -np.inf)
        names.append(name)
        idx.append(int(np.argmax(score)))
    return np.asarray(idx), np.asarray(names)


def occlusion_mask(n_frames: int, n_markers: int, fps: float, rng: np.random.Generator,
                   fraction: float = 0.05) -> np.ndarray:
    """(F, L) bool, True where a marker is unseen: smooth random signals above a threshold, so gaps
    last several frames; about `fraction` of the samples."""
    t = np.arange(n_frames)[:, None, None] / fps
    w = rng.uniform(1.0, 6.0, (1, n_markers, 4))
    phi = rng.uniform(0, 2 * np.pi, (1, n_markers, 4))
    sig = np.sin(w * t + phi).sum(axis=2) / np.sqrt(2.0)
    return sig > np.quantile(sig, 1 - fraction) if sig.size else np.zeros((n_frames, n_markers), bool)
