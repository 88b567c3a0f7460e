"""Fit one sequence: registration, segmentation, fusion scan, fusion mesh, detail refinement.

Every stage writes its results under `<out>/<subject>/<garment>_<action>/` in
the results layout (docs/data-layout.md) through atomic writes, and skips what is
already there unless `force`; frames are independent tasks (registration in
chunks of consecutive frames, so each warm-starts from the previous one) that
run here, in a process pool, or on a Dask cluster.
"""

from __future__ import annotations

import logging
import math
import platform
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.executor import check_cluster, chunks, run_concurrently, run_tasks, slots
from toolkit.io_atomic import write_npy
from toolkit.results import DETAILED, REGISTRATION, ResultsLayout

log = logging.getLogger(__name__)

CLOTH = 1
SEQUENCES_AT_ONCE = 4
REGISTRATION_CHUNK = 10  # frames per registration task: the same split (so the same results) for any --workers


@dataclass
class FitOptions:
    """Settings of `undercloth fit`: model name or path (None = the subject's gender), frame
    selection "a:b:step" over the sequence's frame list, the all-cloth ablation, workers,
    Dask scheduler address, force re-running, strict (stop on an unreadable frame), spec (a data spec
    kind or YAML file used instead of the dataset's own, for ablations of weights and solver settings)."""

    model: str | None = None
    frames: str | None = None
    all_cloth: bool = False
    workers: int = 1
    scheduler: str = "local"
    force: bool = False
    strict: bool = False
    chunk: int | None = None
    max_fusion_points: int = 200_000
    spec: str | None = None


@dataclass(frozen=True)
class SequenceRef:
    """A picklable handle that reopens a sequence in a worker process with what was decided once for it:
    dataset path, subject, name, the dataset's kind, units and its resolved data spec (a dict, defaults
    filled in), so a worker reads neither the spec nor a scan to infer units again."""

    path: str
    subject: str
    name: str
    kind: str
    units: str
    spec: dict

    @classmethod
    def of(cls, seq) -> "SequenceRef":
        """The handle of an open sequence (its dataset's spec loaded and units decided here)."""
        ds = seq.dataset
        return cls(str(Path(ds.source).absolute()), seq.subject, seq.name, ds.kind, ds.units, ds.spec)

    def open(self):
        from toolkit.datasets import Dataset

        return Dataset(self.path, units=self.units, kind=self.kind, spec=self.spec).sequence(self.subject, self.name)


def spec_argument(spec: str | None) -> str | None:
    """`--spec` as run.json records it: a kind name, or a YAML path made absolute (None: the dataset's kind)."""
    if spec and Path(spec).suffix in (".yaml", ".yml"):
        return str(Path(spec).absolute())
    return spec


@dataclass
class StageLog:
    """What a stage did: wall seconds, frames fitted and skipped (already done), warnings."""

    seconds: float = 0.0
    fitted: int = 0
    reused: int = 0
    warnings: list = field(default_factory=list)
    energies: dict = field(default_factory=dict)
    fit_seconds: list = field(default_factory=list)


def select_frames(frames: list[int], spec: str | None) -> list[int]:
    """Frames picked by a python-style slice "a:b:step" over the sorted frame list (None = all)."""
    if not spec:
        return list(frames)
    try:
        parts = [int(p) if p.strip() else None for p in spec.split(":")]
        if len(parts) > 3:
            raise ValueError
        picked = list(frames)[slice(*parts)] if len(parts) > 1 else [list(frames)[parts[0]]]
    except (ValueError, IndexError):
        raise UnderclothError(f"--frames {spec!r}: expected a:b:step (positions in the frame list, "
                              "e.g. 0:60:3)") from None
    if not picked:
        raise UnderclothError(f"--frames {spec!r} selects no frame of the {len(frames)} in the sequence")
    return picked


@lru_cache(maxsize=4)
def cached_model(name: str):
    from toolkit.body import load_model

    return load_model(name)


def _summary(fit, frame: int, seconds: float) -> dict:
    return {"frame": frame, "seconds": seconds, "energies": fit.energies, "iterations": fit.iterations}


def stage_weights(spec: dict, all_cloth: bool) -> dict:
    """The objective weights of the fusion and refinement stages: the spec's, with its
    `all_cloth_weights` on top in the all-cloth ablation (a copy)."""
    weights = dict(spec["weights"])
    if all_cloth:
        weights.update(spec["all_cloth_weights"])
    return weights


def register_chunk(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, force: bool,
                   strict: bool) -> list[dict]:
    """Stage 1 task: fit consecutive frames (T_cloth^k, theta_k), warm-started from the previous frame.

    Textured scans are registered with every point skin. Untextured ones (spec `colour: false`, INRIA)
    have every point cloth (l_skin = 0), so the body is kept inside wide clothing instead of being
    dragged into it; with `initialisation: landmarks` every frame starts from its own given joints
    (init_joints.npz), which a landmark term of weight `weights.joints` then holds; T_cloth^k only
    has to carry the right pose for unposing the fusion scan, not to hug the cloth."""
    from toolkit.fit.frame import FrameFit, fit_frame

    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    joints = seq.init_joints()
    every_frame = joints is not None and spec["initialisation"]["landmarks"]
    results, prev = [], None
    for frame in frames:
        npz = layout.registration(frame)
        if layout.is_done(REGISTRATION, frame) and not force:
            prev = FrameFit.load(npz)
            results.append({"frame": frame, "reused": True})
            continue
        try:
            scan = seq.load_scan(frame, clean=True)
        except UnderclothError as exc:
            if strict:
                raise
            log.warning("skipping frame %06d: %s", frame, exc)
            results.append({"frame": frame, "skipped": str(exc)})
            continue
        t0 = time.perf_counter()
        init_joints = None
        if joints is not None and (prev is None or every_frame):
            row = joints[seq.frame_index(frame)]
            init_joints = row if np.isfinite(row).all(axis=1).sum() >= 3 else None
        labels = None if spec["colour"] else np.full(scan.n_points, CLOTH)
        fit = fit_frame(scan, model, labels=labels, weights=spec["weights"],
                        init=None if init_joints is not None else prev, joints=init_joints, settings=spec["solver"])
        fit.save(npz, units=seq.units)
        results.append(dict(_summary(fit, frame, time.perf_counter() - t0),
                            cleaning={k: v for k, v in scan.cleaning.items() if v}))
        prev = fit
    return results


def segment_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                   force: bool, first: int, done: list[int]) -> list[dict]:
    """Stage 2 task: per-frame MRF labels of the scan's vertices (file order) from the registered template
    (from colour, or from geometry and time over the registered frames `done` for untextured scans);
    the sequence's first frame also gets the labelled preview PNG."""
    from toolkit.geometry import mesh_edges
    from toolkit.segment.prior import semantic_prior
    from toolkit.segment.sequence import segment_and_write, sequence_appearance, sequence_geometry

    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec["segmentation"]
    appearance = None if all_cloth else sequence_appearance(seq, layout, layout, model, spec, first)
    geometry = None if all_cloth or appearance is not None else sequence_geometry(seq, layout, layout, model, spec,
                                                                                   done)
    prior, edges = semantic_prior(model, spec), mesh_edges(model.f)
    results = []
    for frame in frames:
        if (layout.labels(frame).is_file() and not force) or not layout.is_done(REGISTRATION, frame):
            continue
        summary = segment_and_write(seq, frame, layout, layout, model, spec, appearance, prior, edges, all_cloth,
                                    with_preview=frame == first, geometry=geometry)
        results.append({"frame": frame, **summary})
    return results


def frame_labels(layout: ResultsLayout, frame: int, scan) -> np.ndarray:
    """Labels (P,) of a (cleaned) scan's points from the frame's labels file (file vertex order)."""
    labels = np.load(layout.labels(frame))
    return labels[scan.source_index].astype(np.int64)


def build_fusion(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                 max_points: int, force: bool) -> dict:
    """Stages 3-4 task: the fusion scan (zero pose) from the sampled frames, then T_Fu and beta on it."""
    from toolkit.body.lbs import pose_body
    from toolkit.fit.frame import FrameFit, fit_frame
    from toolkit.fusion import FusionScan, merge, thin, unpose_frame
    from toolkit.scan import Scan, write_ply

    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    scale = 1.0 / seq.dataset.scale
    if layout.fusion_mesh.is_file() and not force:
        return {"reused": True}
    t0 = time.perf_counter()
    parts, betas, per_frame = [], [], math.ceil(max_points / len(frames))
    for frame in frames:
        reg = FrameFit.load(layout.registration(frame))
        betas.append(reg.beta)
        scan = seq.load_scan(frame, clean=True)
        posed = pose_body(model, reg.pose, reg.trans, reg.beta, reg.T_Est)
        labels = np.full(scan.n_points, CLOTH) if all_cloth else frame_labels(layout, frame, scan)
        part = thin(FusionScan(scan.points, scan.normals, labels, scan.colors, np.full(scan.n_points, frame)),
                    per_frame, seed=frame)
        part.points, part.normals = unpose_frame(part.points, part.normals, posed.vertices, posed.vertex_transforms)
        parts.append(part)
    fused = merge(parts, max_points)
    colors = None if fused.colors is None else np.clip(fused.colors * 255, 0, 255).astype(np.uint8)
    write_ply(layout.fusion_scan, fused.points * scale, colors=colors, normals=fused.normals)
    write_npy(layout.fusion_scan_labels, fused.labels.astype(np.int8))
    t_scan = time.perf_counter() - t0
    t0 = time.perf_counter()
    canon = Scan(points=fused.points, faces=None, normals=fused.normals, colors=fused.colors,
                 path=str(layout.fusion_scan))
    fu = fit_frame(canon, model, labels=fused.labels, weights=stage_weights(spec, all_cloth),
                   beta=np.mean(betas, axis=0), zero_pose=True, settings=spec["solver"])
    fu.save(layout.fusion_mesh, units=seq.units)
    return {"frames": frames, "points": int(fused.points.shape[0]), "fusion_scan_seconds": t_scan,
            "fusion_mesh_seconds": time.perf_counter() - t0, "energies": fu.energies}


def refine_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, all_cloth: bool,
                  use_fusion: bool, force: bool) -> list[dict]:
    """Stage 5 task: per-frame detailed bodies T_Est^k from T_Fu (or the frame's own registration
    shape without fusion) and theta_k, with the labels and l_skin x refine factor; with the spec's
    `refine.free_pose` the pose moves too, held by the given landmarks (init_joints.npz) if any."""
    from toolkit.body.lbs import pose_body
    from toolkit.fit.frame import FrameFit, fit_frame
    from toolkit.scan import write_ply

    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    weights = stage_weights(spec, all_cloth)
    weights["skin"] *= spec["refine"]["skin_factor"]
    fu = FrameFit.load(layout.fusion_mesh) if use_fusion else None
    units_scale = 1.0 / seq.dataset.scale
    free_pose = bool(spec["refine"]["free_pose"])
    joints = seq.init_joints() if free_pose else None
    results = []
    for frame in frames:
        npz, reg_path = layout.detailed(frame), layout.registration(frame)
        if (layout.is_done(DETAILED, frame) and not force) or not reg_path.is_file():
            continue
        reg = FrameFit.load(reg_path)
        beta = fu.beta if fu is not None else reg.beta
        template = fu.T_Est if fu is not None else model.rest_shape(reg.beta)
        if fu is not None:
            posed = pose_body(model, reg.pose, reg.trans, beta, template).vertices
            write_ply(layout.posed_fusion(frame), posed * units_scale, model.f)
        scan = seq.load_scan(frame, clean=True)
        labels = np.full(scan.n_points, CLOTH) if all_cloth else frame_labels(layout, frame, scan)
        init = FrameFit(pose=reg.pose, trans=reg.trans, beta=beta, T_Est=template, vertices=reg.vertices,
                        faces=reg.faces)
        t0 = time.perf_counter()
        given = None if joints is None else joints[seq.frame_index(frame)]
        fit = fit_frame(scan, model, labels=labels, weights=weights, init=init, template=template, beta=beta,
                        fix_beta=True, fix_pose=not free_pose, settings=spec["solver"], joints=given)
        fit.save(npz, units=seq.units)
        results.append(_summary(fit, frame, time.perf_counter() - t0))
    return results


def _versions() -> dict:
    import numpy
    import scipy

    import toolkit

    out = {"undercloth": toolkit.__version__, "python": platform.python_version(), "numpy": numpy.__version__,
           "scipy": scipy.__version__, "platform": platform.platform()}
    try:
        import open3d

        out["open3d"] = open3d.__version__
    except ImportError:
        pass
    return out


def _previous_timings(layout: ResultsLayout) -> dict:
    """Stage timings of an earlier run of the same sequence (kept for stages a resumed run skips)."""
    try:
        return (layout.read_run() or {}).get("timings", {})
    except UnderclothError:
        return {}


def _collect(stage: StageLog, results: list[dict]) -> None:
    for r in results:
        if r.get("reused"):
            stage.reused += 1
        elif "skipped" in r:
            stage.warnings.append(f"frame {r['frame']:06d}: {r['skipped']}")
        elif "energies" in r:
            stage.fitted += 1
            stage.fit_seconds.append(r["seconds"])
            for k, v in r["energies"].items():
                stage.energies.setdefault(k, []).append(v)
    stage.energies = {k: float(np.mean(v)) for k, v in stage.energies.items()}


def fit_sequence(seq, out_root: str | Path, options: FitOptions) -> dict:
    """Run the five stages on one sequence and write `run.json`; returns its content."""
    from toolkit.body.model import SHIPPED, resolve_model_path

    ref = SequenceRef.of(seq)
    layout = ResultsLayout.of(Path(out_root).absolute(), seq.subject, seq.name)
    model_name = options.model or seq.dataset.model_name(seq.subject)
    if model_name not in SHIPPED:
        model_name = str(resolve_model_path(model_name).absolute())
    cached_model(model_name)
    frames = select_frames(seq.frames, options.frames)
    spec = ref.spec
    workers = slots(options.workers, options.scheduler)
    size = options.chunk or REGISTRATION_CHUNK
    stages: dict[str, StageLog] = {}
    kw = dict(workers=workers, scheduler=options.scheduler)
    t_all = time.perf_counter()
    log.info("%s/%s: %d frames, model %s, %s", seq.subject, seq.name, len(frames), model_name,
             "all cloth" if options.all_cloth else "segmented")

    st = stages["registration"] = StageLog()
    t0 = time.perf_counter()
    res = run_tasks(register_chunk, [(ref, c, layout, model_name, options.force, options.strict)
                                     for c in chunks(frames, size)], desc="registration", **kw)
    _collect(st, [r for chunk in res for r in chunk])
    st.seconds = time.perf_counter() - t0
    done = [f for f in frames if layout.registration(f).is_file()]
    if not done:
        raise UnderclothError(f"{seq.path}: no frame could be registered; see the warnings above")

    st = stages["segmentation"] = StageLog()
    t0 = time.perf_counter()
    if not options.all_cloth:
        from toolkit.segment.sequence import sequence_appearance, sequence_geometry

        if sequence_appearance(seq, layout, layout, cached_model(model_name), spec["segmentation"], done[0]) is None:
            sequence_geometry(seq, layout, layout, cached_model(model_name), spec["segmentation"], done)
    res = run_tasks(segment_frames, [(ref, c, layout, model_name, options.all_cloth, options.force, done[0], done)
                                     for c in chunks(done, math.ceil(len(done) / workers))],
                    desc="segmentation", **kw)
    st.fitted = sum(len(r) for r in res)
    st.seconds = time.perf_counter() - t0

    from toolkit.fusion import sample_frames

    fusion_frames = sample_frames(done, seq.fps, spec["fusion"]["sample_period_s"])
    use_fusion = len(done) > 1
    st = stages["fusion"] = StageLog()
    t0 = time.perf_counter()
    if use_fusion:
        info = run_tasks(build_fusion, [(ref, fusion_frames, layout, model_name, options.all_cloth,
                                         options.max_fusion_points, options.force)], desc="fusion", **kw)[0]
        st.energies = info.get("energies", {})
        st.fitted = 0 if info.get("reused") else 1
    else:
        st.warnings.append("one frame only: no fusion; the detailed body starts from the frame's registration")
        log.warning("%s: one frame only, no fusion; refining from the frame's own registration", seq.path)
    st.seconds = time.perf_counter() - t0

    st = stages["refinement"] = StageLog()
    t0 = time.perf_counter()
    res = run_tasks(refine_frames, [(ref, c, layout, model_name, options.all_cloth, use_fusion, options.force)
                                    for c in chunks(done, math.ceil(len(done) / (workers * 2)))],
                    desc="refinement", **kw)
    _collect(st, [r for chunk in res for r in chunk])
    st.seconds = time.perf_counter() - t0

    previous = _previous_timings(layout)
    timings = {k: (previous[k] if v.fitted == 0 and k in previous else v.seconds) for k, v in stages.items()}
    run = {
        "subject": seq.subject, "sequence": seq.name, "dataset": ref.path,
        "kind": seq.kind, "spec": spec_argument(options.spec), "units": seq.units, "fps": seq.fps, "model": model_name,
        "settings": {**asdict(options), "weights": spec["weights"],
                     "fusion_refinement_weights": stage_weights(spec, options.all_cloth), "refine": spec["refine"],
                     "fusion": spec["fusion"]},
        "frames": frames, "registered": done, "fusion_frames": fusion_frames if use_fusion else [],
        "versions": _versions(),
        "timings": timings | {"total": sum(timings.values()), "this_run": time.perf_counter() - t_all},
        "per_frame_seconds": {k: float(np.median(v.fit_seconds)) for k, v in stages.items() if v.fit_seconds},
        "energies": {k: v.energies for k, v in stages.items()},
        "warnings": [w for v in stages.values() for w in v.warnings],
        "reused": {k: v.reused for k, v in stages.items()},
    }
    layout.write_run(run)
    return run


def fit_path(path: str | Path, out: str | Path, options: FitOptions, subject: str | None = None,
             sequence: str | None = None) -> list[dict]:
    """`undercloth fit`: every selected sequence of a dataset root, or the one sequence folder given."""
    from toolkit.datasets import Dataset

    ds = Dataset(path, kind=options.spec)
    seqs = ds.sequences(subject)
    if sequence:
        seqs = [s for s in seqs if s.name == sequence]
    if not seqs:
        raise UnderclothError(f"{path}: no sequence matches --subject {subject} --sequence {sequence}")
    check_cluster(options.scheduler, inputs=[ds.source], outputs=[out])
    return run_concurrently(fit_sequence, [(s, out, options) for s in seqs], options.scheduler,
                            SEQUENCES_AT_ONCE)
