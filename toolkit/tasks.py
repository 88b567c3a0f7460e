"""The tasks of a sequence's stages, as the pipeline (toolkit.pipeline) schedules them on workers.

Each task reopens its sequence from a `SequenceRef` (spec and units decided once), reads and writes the
results layout (toolkit.results) atomically, skips what is done unless `force`, and calls the paper's
stage on each frame (toolkit.fit.stages; the segmentation in toolkit.segment; the fusion scan in
toolkit.fusion):

- `register_chunk`: stage 1 on consecutive frames, each warm-started from the previous one (the chunk's
  first frame registered before; the order and the re-fits of bad frames in toolkit.tracking);
- `segment_frames`: stage 2, labels of every scan point;
- `build_fusion`: stages 3 and 4, the fusion scan and the fusion mesh T_Fu;
- `refine_frames`: stage 5, the detailed body of every frame.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from toolkit.body.lbs import pose_body
from toolkit.body.model import load_model
from toolkit.datasets import SequenceRef
from toolkit.errors import UnderclothError
from toolkit.executor import ticking
from toolkit.fit.frame import FrameFit
from toolkit.fit.landmarks import sequence_landmarks
from toolkit.fit.quality import frame_quality
from toolkit.fit.stages import fit_fusion_mesh, refine_frame, register_frame
from toolkit.fusion import FusionScan, merge, thin, unpose_frame
from toolkit.geometry import mesh_edges
from toolkit.io_atomic import write_npy
from toolkit.results import DETAILED, REGISTRATION, ResultsLayout
from toolkit.scan import Scan, write_ply
from toolkit.scan.cache import cached_clean_scan
from toolkit.segment.appearance import CLASS_NAMES
from toolkit.segment.frame import CLOTH
from toolkit.segment.prior import semantic_prior
from toolkit.segment.sequence import segment_and_write, sequence_appearance, sequence_geometry

log = logging.getLogger(__name__)


@lru_cache(maxsize=4)
def cached_model(name: str):
    """The body model `name` (a shipped name or a file), loaded once per process."""
    return load_model(name)


def fit_summary(fit: FrameFit, frame: int, seconds: float) -> dict:
    """What run.json keeps of a frame's fit."""
    return {"frame": frame, "seconds": seconds, "energies": fit.energies, "iterations": fit.iterations}


def stage_weights(spec: dict, all_cloth: bool, refinement: bool = False) -> dict:
    """The objective weights of the fusion and refinement stages: the spec's, with its
    `all_cloth_weights` on top in the all-cloth ablation, and its `all_cloth_refine_weights` on top of
    those in the ablation's refinement (a copy)."""
    weights = dict(spec["weights"])
    if all_cloth:
        weights.update(spec["all_cloth_weights"])
        if refinement:
            weights.update(spec["all_cloth_refine_weights"])
    return weights


def fusion_weights(spec: dict, all_cloth: bool) -> dict:
    """The objective weights of the fusion mesh: `stage_weights`, with E_detail of weight `fusion.detail`
    unless they give it one (all_cloth_weights.detail in the all-cloth ablation)."""
    weights = stage_weights(spec, all_cloth)
    weights.setdefault("detail", spec["fusion"]["detail"])
    return weights


def stage_settings(spec: dict, all_cloth: bool) -> dict:
    """The solver settings of the fusion and refinement stages: the spec's `solver:`, with its
    `all_cloth_solver` on top in the all-cloth ablation (a copy there)."""
    return {**spec["solver"], **spec["all_cloth_solver"]} if all_cloth else spec["solver"]


def frame_labels(layout: ResultsLayout, frame: int, scan: Scan, all_cloth: bool = False) -> np.ndarray:
    """Labels (P,) of a (cleaned) scan's points from the frame's labels file (file vertex order); every point
    cloth in the all-cloth ablation."""
    if all_cloth:
        return np.full(scan.n_points, CLOTH)
    labels = np.load(layout.labels(frame))
    return labels[scan.source_index].astype(np.int64)


def intact_fit(path) -> FrameFit | None:
    """The frame fit at path, or None when there is none or it is damaged (then it is redone)."""
    if not path.is_file():
        return None
    try:
        return FrameFit.load(path)
    except UnderclothError as exc:
        log.warning("%s; redoing it", exc)
        return None


def cleaned_scan(seq, layout: ResultsLayout, frame: int) -> Scan:
    """The frame's scan read and cleaned with the spec's `cleaning:` settings, once for all stages (kept in
    the results layout)."""
    return cached_clean_scan(seq.scan_path(frame), layout.cleaned_scan(frame), seq.units,
                             seq.dataset.spec["cleaning"])


def _given_joints(joints: np.ndarray | None, row: int) -> np.ndarray | None:
    """A frame's given joints (J, 3) when at least 3 are known, else None."""
    if joints is None:
        return None
    given = joints[row]
    return given if np.isfinite(given).all(axis=1).sum() >= 3 else None


@dataclass
class Registered:
    """One frame's registration: frame number, fit (FrameFit), quality measures (toolkit.fit.quality)
    and how it started: 'cold', 'warm' (from a neighbour's fit) or 'joints' (given landmarks)."""

    frame: int
    fit: FrameFit
    quality: dict
    start: str


def register_scan(seq, frame: int, scan: Scan, model, spec: dict, prev: FrameFit | None, joints: np.ndarray | None,
                  coarse: bool = False) -> Registered:
    """Stage 1 on one frame (T_cloth^k, theta_k) warm-started from prev (a neighbour's fit; None = a cold
    start, or the frame's given joints: joints (F, J, 3) the sequence's landmarks, sequence_landmarks),
    with its quality measures; coarse: the globals only and no quality (a bridge frame on the way to a
    key frame, toolkit.tracking).

    Textured scans are registered with every point skin. Untextured ones (spec `colour: false`, INRIA)
    have every point cloth, so the body is kept inside wide clothing instead of being dragged into it;
    with `initialisation: landmarks` every frame starts from its own given joints (init_joints.npz),
    which a landmark term of weight `weights.joints` then holds; T_cloth^k only has to carry the right
    pose for unposing the fusion scan, not to hug the cloth."""
    every_frame = joints is not None and spec["initialisation"]["landmarks"]
    given = _given_joints(joints, seq.frame_index(frame)) if prev is None or every_frame else None
    labels = None if spec["colour"] else np.full(scan.n_points, CLOTH)
    settings = dict(spec["solver"], iterations_free_warm=0) if coarse else spec["solver"]
    fit = register_frame(scan, model, spec["weights"], settings, labels, previous=prev, joints=given)
    start = "joints" if given is not None else "warm" if prev is not None else "cold"
    return Registered(frame, fit, {} if coarse else frame_quality_of(spec, scan, fit), start)


def frame_quality_of(spec: dict, scan: Scan, fit: FrameFit) -> dict:
    """The quality measures (toolkit.fit.quality) of a frame's registration: every point skin on textured
    scans, cloth on untextured ones (as registered)."""
    return frame_quality(scan.points, np.full(scan.n_points, bool(spec["colour"])), fit.vertices, fit.faces,
                         fit.energies["total"], spec["tracking"])


def register_and_save(seq, frame: int, model, spec: dict, prev: FrameFit | None, joints: np.ndarray | None,
                      layout: ResultsLayout, strict: bool) -> tuple[dict, Registered | None]:
    """Register one frame from prev (register_scan) and write it: (its summary for run.json, the
    registration), or (a 'skipped' summary, None) when its scan cannot be read (an error with strict)."""
    try:
        scan = cleaned_scan(seq, layout, frame)
    except UnderclothError as exc:
        if strict:
            raise
        log.warning("skipping frame %06d: %s", frame, exc)
        return {"frame": frame, "skipped": str(exc)}, None
    t0 = time.perf_counter()
    reg = register_scan(seq, frame, scan, model, spec, prev, joints)
    reg.fit.save(layout.registration(frame), units=seq.units)
    return dict(fit_summary(reg.fit, frame, time.perf_counter() - t0), quality=reg.quality, start=reg.start,
                cleaning={k: v for k, v in scan.cleaning.items() if v}), reg


def register_chunk(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, force: bool,
                   strict: bool) -> list[dict]:
    """Stage 1 task: fit consecutive frames, each warm-started from the previous one; frames[0] is the
    chunk's key frame, registered before (toolkit.tracking.register_keys), whose fit starts the chunk."""
    seq = ref.open()
    model, joints = cached_model(model_name), sequence_landmarks(seq, ref.spec)
    prev = intact_fit(layout.registration(frames[0]))
    results = []
    for frame in ticking(frames[1:]):
        reused = intact_fit(layout.registration(frame)) if layout.is_done(REGISTRATION, frame) and not force else None
        if reused is not None:
            prev = reused
            results.append({"frame": frame, "reused": True})
            continue
        summary, reg = register_and_save(seq, frame, model, ref.spec, prev, joints, layout, strict)
        results.append(summary)
        prev = reg.fit if reg is not None else prev
    return results


def appearance_frame(seq, layout: ResultsLayout, frames: list[int]) -> int:
    """The frame the sequence's colour model is fitted on: the first of frames whose cleaned scan has
    colours; the first frame when none has or the dataset kind has no colour."""
    if seq.dataset.spec["colour"]:
        return next((f for f in frames if cleaned_scan(seq, layout, f).colors is not None), frames[0])
    return frames[0]


def intact_labels(layout: ResultsLayout, frame: int, scan: Scan) -> bool:
    """Whether the frame's labels file is there and whole: one label of CLASS_NAMES per vertex of the
    scan's file. A damaged one (cut short, another length, other values) is warned about and redone."""
    path = layout.labels(frame)
    if not path.is_file():
        return False
    try:
        labels = np.load(path, allow_pickle=False)
        whole = (labels.shape == (scan.source_points,) and labels.dtype.kind in "iu"
                 and 0 <= labels.min() and labels.max() < len(CLASS_NAMES))
        problem = "" if whole else f"{labels.dtype} {labels.shape} for {scan.source_points} scan vertices"
    except (OSError, ValueError, EOFError) as exc:
        problem = str(exc) or type(exc).__name__
    if problem:
        log.warning("%s: damaged labels (%s); redoing them", path, problem)
    return not problem


def colour_downgrade(ref: SequenceRef, scan: Scan, all_cloth: bool, by_geometry: bool, strict: bool) -> dict | None:
    """A frame's run.json `downgrades` entry when its scan has no colours although the dataset kind finds
    skin from colour (spec `colour: true`): {file, problem, done}, done what was done instead (every point
    labelled cloth, or, when no scan of the sequence has colours, by_geometry: skin from geometry and
    time); None when nothing is downgraded (the scan has colours, the kind has none, or all_cloth). With
    strict an UnderclothError naming the file and the fix instead."""
    if all_cloth or not ref.spec["colour"] or scan.colors is not None:
        return None
    done = ("skin found from geometry and time (no scan of the sequence has colours)" if by_geometry
            else "every point labelled cloth")
    if strict:
        raise UnderclothError(f"{scan.path}: the scan has no vertex colours, but the dataset kind '{ref.kind}' finds "
                              "skin from colour; re-export it with per-vertex colours, leave the frame out with "
                              "--frames, fit it as untextured (--spec inria), or run without --strict (then "
                              f"{done}, recorded in run.json's downgrades)")
    return {"file": scan.path, "problem": "no vertex colours", "done": done}


def segment_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                   force: bool, strict: bool, first: int, done: list[int]) -> list[dict]:
    """Stage 2 task: per-frame MRF labels of the scan's vertices (file order) from the registered template
    (from colour, the colour model fitted on frame `first`, or from geometry and time over the registered
    frames `done` for untextured scans); frame `first` also gets the labelled preview PNG. Every registered frame's summary, with
    'reused' for intact labels kept and its `colour_downgrade` (strict: an error) if any."""
    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec["segmentation"]
    appearance = None if all_cloth else sequence_appearance(seq, layout, layout, model, spec, first)
    geometry = None if all_cloth or appearance is not None else sequence_geometry(seq, layout, layout, model, spec,
                                                                                   done)
    prior, edges = semantic_prior(model, spec), mesh_edges(model.f)
    results = []
    for frame in ticking(frames):
        if not layout.is_done(REGISTRATION, frame):
            continue
        scan = cleaned_scan(seq, layout, frame)
        downgrade = colour_downgrade(ref, scan, all_cloth, geometry is not None, strict)
        summary = {"frame": frame} | ({"downgrade": downgrade} if downgrade else {})
        if intact_labels(layout, frame, scan) and not force:
            results.append(summary | {"reused": True})
            continue
        results.append(summary | segment_and_write(seq, frame, layout, layout, model, spec, appearance, prior, edges,
                                                   all_cloth, with_preview=frame == first, geometry=geometry))
    return results


def _fusion_scan(seq, frames: list[int], layout: ResultsLayout, model, all_cloth: bool,
                 max_points: int) -> tuple[FusionScan, list]:
    """Stage 3: the sampled frames' scan points unposed into the zero pose by their registrations, at most
    max_points in all: (fusion scan, the registrations' betas)."""
    parts, betas, per_frame = [], [], math.ceil(max_points / len(frames))
    for frame in frames:
        reg = FrameFit.load(layout.registration(frame))
        betas.append(reg.beta)
        scan = cleaned_scan(seq, layout, frame)
        posed = pose_body(model, reg.pose, reg.trans, reg.beta, reg.T_Est)
        labels = frame_labels(layout, frame, scan, all_cloth)
        part = thin(FusionScan(scan.points, scan.normals, labels, scan.colors, np.full(scan.n_points, frame)),
                    per_frame, seed=frame)
        part.points, part.normals = unpose_frame(part.points, part.normals, posed.vertices, posed.vertex_transforms)
        parts.append(part)
    return merge(parts, max_points), betas


def fusion_start_shapes(fusion: dict, betas: list[np.ndarray]) -> list[np.ndarray]:
    """The betas (B,) the fusion mesh is fitted from (the spec's `fusion.start_shapes`, in order): `mean` the
    model's mean shape (zeros), `registrations` the mean of the registrations' betas (B,) each, fitted to
    the clothed scans as if naked and so carrying the clothing's thickness."""
    mean = np.mean(betas, axis=0)
    return [mean if name == "registrations" else np.zeros_like(mean) for name in fusion["start_shapes"]]


def fusion_mesh_from(canon: Scan, model, labels: np.ndarray, weights: dict, settings: dict,
                     starts: list[np.ndarray], margin: float = 0.0) -> FrameFit:
    """Stage 4 from each start beta (B,) of `starts`: the fit from the first start, unless another ends at an
    energy lower than its by more than the fraction `margin` (then the fit of lowest energy)."""
    fits = [fit_fusion_mesh(canon, model, labels, weights, settings, beta=beta) for beta in starts]
    best = min(fits, key=lambda fit: fit.energies["total"])
    return fits[0] if best.energies["total"] >= (1.0 - margin) * fits[0].energies["total"] else best


def build_fusion(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                 max_points: int, force: bool) -> dict:
    """Stages 3-4 task: the fusion scan (zero pose) from the sampled frames, then T_Fu and beta on it: fitted
    from each of the spec's start shapes, the fit of lowest energy kept."""
    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    if not force and intact_fit(layout.fusion_mesh) is not None:
        return {"reused": True}
    t0 = time.perf_counter()
    fused, betas = _fusion_scan(seq, frames, layout, model, all_cloth, max_points)
    colors = None if fused.colors is None else np.clip(fused.colors * 255, 0, 255).astype(np.uint8)
    write_ply(layout.fusion_scan, fused.points * (1.0 / seq.dataset.scale), colors=colors, normals=fused.normals)
    write_npy(layout.fusion_scan_labels, fused.labels.astype(np.int8))
    t_scan = time.perf_counter() - t0
    t0 = time.perf_counter()
    canon = Scan(points=fused.points, faces=None, normals=fused.normals, colors=fused.colors,
                 path=str(layout.fusion_scan))
    fu = fusion_mesh_from(canon, model, fused.labels, fusion_weights(spec, all_cloth), stage_settings(spec, all_cloth),
                          fusion_start_shapes(spec["fusion"], betas), 0.0 if all_cloth else spec["fusion"]["start_margin"])
    fu.save(layout.fusion_mesh, units=seq.units)
    return {"frames": frames, "points": int(fused.points.shape[0]), "fusion_scan_seconds": t_scan,
            "fusion_mesh_seconds": time.perf_counter() - t0, "energies": fu.energies}


def refine_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                  use_fusion: bool, force: bool) -> list[dict]:
    """Stage 5 task: per-frame detailed bodies T_Est^k from T_Fu (or the frame's own registration
    shape without fusion) and theta_k, with the labels, l_skin x refine factor and E_detail of weight
    refine.detail (the weights' own in the all-cloth ablation: all_cloth_refine_weights over
    all_cloth_weights, `stage_weights`); with the spec's
    `refine.free_pose` the pose moves too, held by the given landmarks
    (init_joints.npz) if any.
    Also writes T_Fu posed in each frame (in the refined pose with free_pose)."""
    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    weights = stage_weights(spec, all_cloth, refinement=True)
    weights["skin"] *= spec["refine"]["skin_factor"]
    weights.setdefault("detail", spec["refine"]["detail"])
    settings = stage_settings(spec, all_cloth)
    fu = FrameFit.load(layout.fusion_mesh) if use_fusion else None
    free_pose = bool(spec["refine"]["free_pose"])
    joints = sequence_landmarks(seq, spec) if free_pose else None
    results = []
    for frame in ticking(frames):
        npz, reg_path = layout.detailed(frame), layout.registration(frame)
        finished = layout.is_done(DETAILED, frame) and not force and intact_fit(npz) is not None
        if finished or not reg_path.is_file():
            continue
        reg = FrameFit.load(reg_path)
        beta = fu.beta if fu is not None else reg.beta
        template = fu.T_Est if fu is not None else model.rest_shape(reg.beta)
        scan = cleaned_scan(seq, layout, frame)
        labels = frame_labels(layout, frame, scan, all_cloth)
        t0 = time.perf_counter()
        given = None if joints is None else joints[seq.frame_index(frame)]
        fit = refine_frame(scan, model, labels, weights, settings, reg, template, beta, free_pose=free_pose,
                           joints=given)
        if fu is not None:
            posed = pose_body(model, fit.pose, fit.trans, beta, template).vertices
            write_ply(layout.posed_fusion(frame), posed * (1.0 / seq.dataset.scale), model.f)
        fit.save(npz, units=seq.units)
        results.append(fit_summary(fit, frame, time.perf_counter() - t0))
    return results
