"""The INRIA protocol: marker-to-body errors with correspondences found automatically in several frames.

Markers are not attached to known body vertices: in each of n correspondence
frames, every visible marker is matched to its nearest body vertex; each set of
matches gives an error per frame and marker (distance from the marker to its
matched vertex in that frame), and the errors are averaged over the sets, which
removes most of the correspondence error. Outputs: per-frame average landmark
error, the cumulative curve (share of landmarks with error below d mm) and
the mean error per marker grouped by body region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from eval.buff import read_body
from eval.layout import MethodSource, result_sequences
from eval.metrics import MM_PER_M
from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.geometry import PointIndex
from toolkit.results import frame_files


def correspondence_frames(usable: np.ndarray, n_sets: int) -> np.ndarray:
    """Indices of up to n_sets frames spread evenly over the usable ones (usable (K,) bool)."""
    idx = np.flatnonzero(usable)
    if len(idx) <= n_sets:
        return idx
    return idx[np.unique(np.round(np.linspace(0, len(idx) - 1, n_sets)).astype(int))]


def landmark_errors(bodies: np.ndarray, markers: np.ndarray, n_sets: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Marker errors (K, L) in metres averaged over correspondence sets, and the correspondence frame indices.

    bodies (K, N, 3) body vertices per frame in one topology, NaN rows for frames
    without a body; markers (K, L, 3), NaN where unseen. An error is NaN where the
    marker is unseen, the frame has no body, or no set matched that marker.
    """
    has_body = np.isfinite(bodies).all(axis=(1, 2))
    seen = np.isfinite(markers).all(axis=2)
    sets = correspondence_frames(has_body & seen.any(axis=1), n_sets)
    total = np.zeros(seen.shape)
    count = np.zeros(seen.shape)
    for c in sets:
        vis = np.flatnonzero(seen[c])
        _, idx = PointIndex(bodies[c]).nearest(markers[c, vis])
        err = np.linalg.norm(bodies[:, idx] - markers[:, vis], axis=2)
        ok = np.isfinite(err)
        total[:, vis] += np.where(ok, err, 0.0)
        count[:, vis] += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan), sets


def cumulative_curve(errors_mm: np.ndarray, d_max: float | None = None, n: int = 201) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds d (n,) in mm and the share (n,) in [0, 1] of finite errors that are <= d."""
    e = np.sort(np.asarray(errors_mm, dtype=np.float64)[np.isfinite(errors_mm)])
    if d_max is None:
        d_max = float(e[-1]) if e.size else 1.0
    d = np.linspace(0.0, d_max, n)
    share = np.searchsorted(e, d, side="right") / e.size if e.size else np.zeros_like(d)
    return d, share


MARKER_REGIONS = (("head", ("head", "neck")), ("hands", ("wrist", "hand")), ("arms", ("shoulder", "arm", "elbow")),
                  ("torso", ("sternum", "back", "belly", "sacrum", "pelvis")), ("legs", ("thigh", "knee", "shin")),
                  ("feet", ("ankle", "heel", "toe")))


def marker_region(name: str) -> str:
    """The body region of a marker from its name (the first region whose word it contains; 'other' if none)."""
    return next((region for region, words in MARKER_REGIONS if any(w in name for w in words)), "other")


def marker_table(marks: list["LandmarkErrors"]) -> str:
    """Markdown table of the mean error (mm) per marker, grouped by body region (a bold mean row per
    region), one column per method, over every sequence given."""
    methods = list(dict.fromkeys(m.method for m in marks))
    names = list(dict.fromkeys(n for m in marks for n in m.names))
    per = {(m.method, n): [] for m in marks for n in m.names}
    for m in marks:
        for j, n in enumerate(m.names):
            per[(m.method, n)].append(m.errors[:, j])

    def cell(values: list[np.ndarray]) -> str:
        e = np.concatenate(values) if values else np.array([])
        e = e[np.isfinite(e)]
        return f"{e.mean():.1f}" if e.size else "–"

    lines = ["| region / marker | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    regions = [r for r, _ in MARKER_REGIONS] + ["other"]
    for region in regions:
        members = [n for n in names if marker_region(n) == region]
        if not members:
            continue
        lines.append(f"| **{region}** | " + " | ".join(
            f"**{cell([v for n in members for v in per.get((m, n), [])])}**" for m in methods) + " |")
        lines += [f"| {n.replace('_', ' ')} | " + " | ".join(cell(per.get((m, n), [])) for m in methods) + " |"
                  for n in members]
    return "\n".join(lines) + "\n"


@dataclass
class LandmarkErrors:
    """One method on one sequence: errors (K, L) in mm per scan frame and marker, NaN where not measurable."""

    subject: str
    seq: str
    method: str
    frames: list[int]
    names: list[str]
    errors: np.ndarray
    correspondence_frames: list[int]

    def frame_mean(self) -> np.ndarray:
        """Per-frame average landmark error (K,) in mm (NaN for frames with none)."""
        ok = np.isfinite(self.errors)
        with np.errstate(invalid="ignore"):
            return np.where(ok.any(axis=1), np.nansum(self.errors, axis=1) / np.maximum(ok.sum(axis=1), 1), np.nan)

    def mean(self) -> float:
        """Mean landmark error over all measured (frame, marker) pairs, mm."""
        e = self.errors[np.isfinite(self.errors)]
        return float(e.mean()) if e.size else float("nan")

    def as_dict(self) -> dict:
        return {"subject": self.subject, "sequence": self.seq, "method": self.method, "frames": self.frames,
                "marker_names": self.names, "correspondence_frames": self.correspondence_frames,
                "mean": self.mean(), "median": float(np.nanmedian(self.errors)) if np.isfinite(self.errors).any()
                else float("nan"), "frame_mean": self.frame_mean().tolist()}


def method_bodies(m: MethodSource, subject: str, seq: str, frames: list[int], scale: float) -> np.ndarray:
    """Body vertices (K, N, 3) in metres for the scan frames, NaN rows where the method has none; one topology required."""
    files = frame_files(m.folder_path(subject, seq), seq)
    out, n = None, None
    for k, f in enumerate(frames):
        if f not in files:
            continue
        V, _ = read_body(files[f], scale)
        if out is None:
            n = len(V)
            out = np.full((len(frames), n, 3), np.nan)
        elif len(V) != n:
            raise UnderclothError(f"{files[f]}: {len(V)} vertices where earlier frames of {m.name} have {n}; the "
                                  "landmark protocol needs one topology per method across a sequence")
        out[k] = V
    return out if out is not None else np.full((len(frames), 1, 3), np.nan)


def evaluate_inria(ds: Dataset, methods: list[MethodSource], n_sets: int = 10,
                   progress: bool = True) -> list[LandmarkErrors]:
    """Landmark errors of every method on every result sequence that has ground-truth markers in ds."""
    out = []
    pairs = [(s, q) for s, q in result_sequences(methods)
             if ds.has_ground_truth and ds.sequence_dir(s, q).is_dir()
             and (ds.ground_truth_dir(s, q) / "markers.npz").is_file()]
    for subject, seq in tqdm(pairs, desc="landmark errors", unit="seq", disable=not (progress and pairs),
                             leave=False):
        sequence = ds.sequence(subject, seq)
        markers = sequence.markers()
        for m in methods:
            if not frame_files(m.folder_path(subject, seq), seq):
                continue
            bodies = method_bodies(m, subject, seq, sequence.frames, ds.scale)
            err, sets = landmark_errors(bodies, markers["positions"], n_sets)
            out.append(LandmarkErrors(subject, seq, m.name, sequence.frames, list(markers["names"]),
                                      err * MM_PER_M, [sequence.frames[i] for i in sets]))
    return out
