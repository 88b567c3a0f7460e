"""The BUFF protocol: per-frame and per-sequence surface errors of every method against the ground-truth bodies, and Table 1.

A frame's number is the mean over ground-truth vertices of the distance to the
estimated surface in the same pose (mm); a sequence's is the mean over its
frames. The table follows the supplementary's Table 1: one block per motion,
columns per subject grouped by cloth style, then an average; rows per method.
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from eval.layout import MethodSource, result_sequences
from eval.metrics import (REPORT_PARTS, body_transforms, model_part_labels, part_labels_by_nearest, part_means,
                          sequence_mean, surface_error, unposed_surface_error)
from toolkit.body.model import BodyModel, load_model
from toolkit.datasets import Dataset, split_sequence_name
from toolkit.errors import UnderclothError
from toolkit.geometry import MeshQuery
from toolkit.results import ResultsLayout, frame_files
from toolkit.scan import read_mesh

log = logging.getLogger(__name__)

DIRECTIONS = ("forward", "reverse", "symmetric")
FIT_KEYS = ("pose", "trans", "beta", "T_Est")


def read_body(path: Path, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) in metres and faces (M, 3) of a body PLY in units of `scale` metres (a mesh; no faces is an error)."""
    V, F = read_mesh(path)
    return np.asarray(V, dtype=np.float64) * scale, np.asarray(F, dtype=np.int64)


@lru_cache(maxsize=4)
def _model(name: str) -> BodyModel:
    return load_model(name)


def run_model(results: ResultsLayout) -> str | None:
    """The body model name a results sequence was fitted with (`model` in its run.json), or None."""
    return (results.read_run() or {}).get("model")


def read_transforms(ply_path: Path, n_vertices: int, model_name: str | None = None) -> np.ndarray | None:
    """Per-vertex skinning transforms (N, 3, 4), metres, of a body PLY from the npz beside it, or None.

    The npz gives them as `vertex_transforms`, or as a frame fit (pose, trans,
    beta, T_Est) posed with the named body model.
    """
    npz = ply_path.with_suffix(".npz")
    if not npz.is_file():
        return None
    with np.load(npz) as data:
        if "vertex_transforms" in data:
            T = np.asarray(data["vertex_transforms"], dtype=np.float64)
        elif model_name and all(k in data for k in FIT_KEYS):
            model = _model(model_name)
            if data["T_Est"].shape != (model.n_vertices, 3):
                raise UnderclothError(f"{npz}: T_Est is {data['T_Est'].shape} but model {model_name} has "
                                      f"{model.n_vertices} vertices; give the run's model in its run.json")
            T = body_transforms(model, data["pose"], data["trans"], data["beta"], data["T_Est"])
        else:
            return None
    if T.shape != (n_vertices, 3, 4):
        raise UnderclothError(f"{npz}: skinning transforms for {T.shape[0]} vertices but {ply_path.name} has "
                              f"{n_vertices}; write the npz again with the body")
    return T


@dataclass
class GroundTruthFrame:
    """One frame's ground-truth body: V (N, 3) metres, F (M, 3), its closest-point query (built once for every
    method), its skinning transforms (N, 3, 4) or None, the subject's zero-pose body (V, F) or None, and
    the body part (index into REPORT_PARTS) of every vertex (N,) when it is in the subject model's topology,
    else None (parts then come from the nearest vertices of an estimate in the model's topology)."""

    V: np.ndarray
    F: np.ndarray
    query: MeshQuery
    transforms: np.ndarray | None
    rest: tuple[np.ndarray, np.ndarray] | None
    parts: np.ndarray | None = None

    @classmethod
    def read(cls, path: Path, scale: float, rest: tuple[np.ndarray, np.ndarray] | None,
             model: BodyModel | None = None) -> "GroundTruthFrame":
        V, F = read_body(path, scale)
        parts = model_part_labels(model) if model is not None and len(V) == model.n_vertices else None
        return cls(V, F, MeshQuery(V, F), read_transforms(path, len(V)), rest, parts)

    def part_labels(self, est_V: np.ndarray, model: BodyModel | None) -> np.ndarray | None:
        """Part labels (N,) of the ground-truth vertices: its own, else from the nearest vertex of an estimate
        (Ne, 3) in the topology of `model`, else None."""
        if self.parts is not None:
            return self.parts
        if model is not None and len(est_V) == model.n_vertices:
            return part_labels_by_nearest(self.V, est_V, model_part_labels(model))
        return None


@dataclass
class SequenceErrors:
    """One method on one sequence: per ground-truth frame, the posed (and, when transforms exist, unposed) summaries in mm.

    frames (K,) ground-truth frame numbers; posed[k] / unposed[k] are
    `SurfaceError.summary()` dicts or None where the method has no body (or no transforms).
    """

    subject: str
    seq: str
    method: str
    frames: list[int]
    posed: list[dict | None] = field(default_factory=list)
    unposed: list[dict | None] = field(default_factory=list)

    @property
    def garment(self) -> str:
        return split_sequence_name(self.seq)[0]

    @property
    def action(self) -> str:
        return split_sequence_name(self.seq)[1]

    @property
    def missing(self) -> list[int]:
        """Ground-truth frames the method has no body for."""
        return [f for f, s in zip(self.frames, self.posed) if s is None]

    def frame_values(self, direction: str = "forward", stat: str = "mean", unposed: bool = False) -> np.ndarray:
        """Per-frame statistic (K,) in mm, NaN where missing."""
        rows = self.unposed if unposed else self.posed
        return np.array([np.nan if s is None else s[direction][stat] for s in rows], dtype=np.float64)

    def mean(self, direction: str = "forward", unposed: bool = False) -> float:
        """The sequence's number: the mean over frames of the per-frame means (mm)."""
        return sequence_mean(self.frame_values(direction, "mean", unposed))

    def part_means(self) -> dict[str, float]:
        """Ground truth to estimate per body part of REPORT_PARTS: the mean over frames (mm, NaN where unknown)."""
        rows = [s.get("parts") for s in self.posed if s is not None]
        return {p: sequence_mean(np.array([r[p] if r else np.nan for r in rows], dtype=np.float64))
                for p in REPORT_PARTS}

    def as_dict(self) -> dict:
        """JSON-ready record with per-frame values and the sequence summary."""
        summary = {d: {s: sequence_mean(self.frame_values(d, s)) for s in ("mean", "median", "rms", "p95")}
                   for d in DIRECTIONS}
        if any(u is not None for u in self.unposed):
            summary["unposed"] = {d: self.mean(d, unposed=True) for d in DIRECTIONS}
        summary["parts"] = self.part_means()
        return {"subject": self.subject, "sequence": self.seq, "garment": self.garment, "action": self.action,
                "method": self.method, "frames": self.frames, "missing_frames": self.missing,
                "per_frame": self.posed, "per_frame_unposed": self.unposed, "summary": summary}


def evaluate_frame(gt: GroundTruthFrame, est_path: Path, scale: float,
                   model_name: str | None = None) -> tuple[dict, dict | None]:
    """Posed summary of one method's body for one frame (with `parts`, the ground-truth-to-estimate mean per body
    part, when parts are known) and, when the body has skinning transforms, the unposed one (against the frame's
    body unposed with its own transforms, else the subject's minimal body)."""
    est_V, est_F = read_body(est_path, scale)
    err = surface_error(gt.V, gt.F, est_V, est_F, gt.query)
    posed = err.summary()
    labels = gt.part_labels(est_V, _model(model_name) if model_name else None)
    if labels is not None:
        posed["parts"] = part_means(err.gt_to_est, labels)
    est_T = read_transforms(est_path, len(est_V), model_name)
    if est_T is None or (gt.transforms is None and gt.rest is None):
        return posed, None
    if gt.transforms is not None:
        return posed, unposed_surface_error(gt.V, gt.F, est_V, est_F, est_T, gt.transforms).summary()
    return posed, unposed_surface_error(*gt.rest, est_V, est_F, est_T).summary()


def frame_gaps(records: list[SequenceErrors]) -> tuple[list[int], dict[str, list[int]]]:
    """Of one sequence's methods: the ground-truth frames some method has a body for (those evaluated, e.g. every
    third with `--frames 0:60:3`), and per method the ones of those it lacks (a real gap, worth a warning)."""
    missing = {r.method: set(r.missing) for r in records}
    evaluated = [f for f in records[0].frames if any(f not in m for m in missing.values())]
    return evaluated, {name: [f for f in evaluated if f in m] for name, m in missing.items()}


@dataclass
class BuffResults:
    """Every method's SequenceErrors, and the result sequences that have no ground truth."""

    sequences: list[SequenceErrors]
    methods: list[str]
    no_ground_truth: list[tuple[str, str]]

    def as_dict(self) -> dict:
        return {"methods": self.methods, "sequences": [s.as_dict() for s in self.sequences],
                "no_ground_truth": [list(p) for p in self.no_ground_truth]}


def ground_truth_frames(ds: Dataset, subject: str, seq: str) -> dict[int, Path]:
    """Frame number -> ground-truth body PLY of one sequence (empty when the dataset has none for it)."""
    if not ds.has_ground_truth or not ds.sequence_dir(subject, seq).is_dir():
        return {}
    sequence = ds.sequence(subject, seq)
    paths = {f: sequence.gt_body_path(f) for f in sequence.frames}
    return {f: p for f, p in paths.items() if p is not None}


def evaluate_buff(ds: Dataset, methods: list[MethodSource], progress: bool = True) -> BuffResults:
    """Per-frame errors of every method on every result sequence that has per-frame ground-truth bodies in ds.

    Results and ground truth are both read in the dataset's units.
    """
    jobs, no_gt = [], []
    for subject, seq in result_sequences(methods):
        gt_frames = ground_truth_frames(ds, subject, seq)
        if not gt_frames:
            no_gt.append((subject, seq))
            continue
        present = {m: frame_files(m.folder_path(subject, seq), seq) for m in methods}
        jobs.append((subject, seq, gt_frames, {m: v for m, v in present.items() if v}))
    if no_gt:
        log.info("no per-frame ground-truth bodies for %s", ", ".join(f"{s}/{q}" for s, q in no_gt))
    out = []
    with tqdm(total=sum(len(j[2]) for j in jobs), desc="BUFF errors", unit="frame", disable=not progress,
              leave=False) as bar:
        for subject, seq, gt_frames, present in jobs:
            recs = {m: SequenceErrors(subject, seq, m.name, list(gt_frames)) for m in present}
            models = {m: run_model(m.results(subject, seq)) for m in present}
            rest = ds.minimal_body(subject)
            gt_model = _model(next((n for n in models.values() if n), ds.model_name(subject)))
            for frame, gt_path in gt_frames.items():
                gt = GroundTruthFrame.read(gt_path, ds.scale, rest, gt_model)
                for m, files in present.items():
                    posed, unposed = (evaluate_frame(gt, files[frame], ds.scale, models[m]) if frame in files
                                      else (None, None))
                    recs[m].posed.append(posed)
                    recs[m].unposed.append(unposed)
                bar.update()
            evaluated, gaps = frame_gaps(list(recs.values()))
            for method, lacking in gaps.items():
                if lacking:
                    log.warning("%s: no body for %d of the %d frames other methods have in %s/%s", method,
                                len(lacking), len(evaluated), subject, seq)
            out.extend(recs.values())
    return BuffResults(sequences=out, methods=[m.name for m in methods], no_ground_truth=no_gt)


@dataclass
class Table:
    """Table 1: columns (garment, subject); blocks[action][method] = per-column values (mm, NaN = no result)."""

    columns: list[tuple[str, str]]
    blocks: dict[str, dict[str, list[float]]]

    def average(self, action: str, method: str) -> float:
        """The block's average column: the mean over the method's available cells."""
        v = np.asarray(self.blocks[action][method], dtype=np.float64)
        return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")

    def as_dict(self) -> dict:
        return {"columns": [list(c) for c in self.columns],
                "blocks": {a: {m: {"values": v, "average": self.average(a, m)} for m, v in rows.items()}
                           for a, rows in self.blocks.items()}}


def _ordered(values: list[str], preferred: list[str] | None) -> list[str]:
    """Unique values, those in `preferred` first in its order, then the rest sorted."""
    pref = [v for v in (preferred or []) if v in values]
    return pref + sorted(set(values) - set(pref))


def buff_table(results: BuffResults, direction: str = "forward", unposed: bool = False,
               subjects: list[str] | None = None, garments: list[str] | None = None,
               actions: list[str] | None = None) -> Table:
    """Sequence means arranged as Table 1; subjects/garments/actions give the preferred order (e.g. the data spec's)."""
    seqs = results.sequences
    g_order = _ordered([s.garment for s in seqs], garments)
    s_order = _ordered([s.subject for s in seqs], subjects)
    cols = [(g, s) for g in g_order for s in s_order if any(r.garment == g and r.subject == s for r in seqs)]
    blocks: dict[str, dict[str, list[float]]] = {}
    for a in _ordered([s.action for s in seqs], actions):
        blocks[a] = {}
        for m in results.methods:
            cell = {(r.garment, r.subject): r.mean(direction, unposed) for r in seqs if r.action == a and r.method == m}
            if cell:
                blocks[a][m] = [cell.get(c, float("nan")) for c in cols]
    return Table(columns=cols, blocks=blocks)


def part_table(results: BuffResults, garments: list[str] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    """Ground-truth-to-estimate error per body part: {garment: {method: {part: mm, 'all': mm}}}, each the mean
    over the garment's sequences (subjects and actions) that have part labels."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for g in _ordered([s.garment for s in results.sequences], garments):
        for m in results.methods:
            recs = [r for r in results.sequences if r.garment == g and r.method == m]
            parts = [r.part_means() for r in recs]
            if not recs or all(np.isnan(list(p.values())).all() for p in parts):
                continue
            row = {p: sequence_mean(np.array([q[p] for q in parts])) for p in REPORT_PARTS}
            row["all"] = sequence_mean(np.array([r.mean() for r in recs]))
            out.setdefault(g, {})[m] = row
    return out


def part_table_markdown(table: dict[str, dict[str, dict[str, float]]], garment_names: dict[str, str] | None = None) -> str:
    """The per-part table as Markdown: a header row per garment, one row per method, a column per part."""
    cols = [*REPORT_PARTS, "all"]
    lines = ["| method | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for g, rows in table.items():
        lines.append(f"| **{(garment_names or {}).get(g, g)}** |" + " |" * len(cols))
        lines += [f"| {m} | " + " | ".join(_fmt(row[c]) for c in cols) + " |" for m, row in rows.items()]
    return "\n".join(lines) + "\n"


def _fmt(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{v:.2f}"


def table_markdown(table: Table, garment_names: dict[str, str] | None = None,
                   action_names: dict[str, str] | None = None) -> str:
    """The table as Markdown in the supplementary's layout (a cloth-style row, then per motion a subject row and method rows)."""
    gn, an = garment_names or {}, action_names or {}
    styles, prev = [], None
    for g, _ in table.columns:
        styles.append(gn.get(g, g) if g != prev else "")
        prev = g
    lines = ["| cloth style | " + " | ".join(styles) + " | Avrg. |",
             "|---|" + "---:|" * (len(table.columns) + 1)]
    for action, rows in table.blocks.items():
        title = an.get(action, action.replace("_", " "))
        lines.append(f"| **{title}** | " + " | ".join(f"**{s}**" for _, s in table.columns) + " | **Avrg.** |")
        for m, vals in rows.items():
            lines.append(f"| {m} | " + " | ".join(_fmt(v) for v in vals) + f" | {_fmt(table.average(action, m))} |")
    text = "\n".join(lines) + "\n"
    if any(not np.isfinite(v) for rows in table.blocks.values() for vals in rows.values() for v in vals):
        text += "\n– : no result for that sequence; averages are over the available cells.\n"
    return text


def table_csv(table: Table) -> str:
    """The table as CSV: one row per (motion, method), one column per garment/subject, then the average."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["motion", "method"] + [f"{g}/{s}" for g, s in table.columns] + ["average"])
    for action, rows in table.blocks.items():
        for m, vals in rows.items():
            w.writerow([action, m] + [f"{v:.4f}" if np.isfinite(v) else "" for v in vals]
                       + [f"{table.average(action, m):.4f}"])
    return buf.getvalue()
