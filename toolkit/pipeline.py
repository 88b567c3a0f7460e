"""Scheduling of a sequence's fit: the five stages as tasks, their bookkeeping, `run.json`.

Registration, segmentation, fusion scan, fusion mesh, detail refinement (toolkit.tasks; the paper's
stages on a frame in toolkit.fit.stages). Every stage writes its results in the results layout
(docs/data-layout.md, toolkit.results) through atomic writes and skips what is already there unless
`force`; what is there counts only if this run's settings made it (toolkit.provenance: otherwise the
stage and the later ones are redone), and one run at a time writes a sequence's results. Frames are
independent tasks (registration in chunks of consecutive frames, each warm-started from the
previous one and the first from the key frames registered before them, toolkit.tracking) that run here, in a process pool, or on a Dask cluster.
"""

from __future__ import annotations

import logging
import math
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from toolkit.baselines import BASELINES, BUILT_ON, baseline_frames
from toolkit.body.model import SHIPPED, resolve_model_path
from toolkit.datasets import Dataset, SequenceRef
from toolkit.errors import UnderclothError
from toolkit.executor import check_cluster, chunks, run_concurrently, run_tasks, slots
from toolkit.fusion import sample_frames
from toolkit.provenance import baseline_keys, file_stamp, prepare_stage, run_lock, stage_keys
from toolkit.results import ABLATIONS, DETAILED, FUSION, REGISTRATION, ResultsLayout
from toolkit.segment.sequence import sequence_appearance, sequence_geometry
from toolkit.tasks import (appearance_frame, build_fusion, cached_model, refine_frames, segment_frames,
                           stage_weights)
from toolkit.tracking import register_sequence

log = logging.getLogger(__name__)

SEQUENCES_AT_ONCE = 4
REGISTRATION_CHUNK = 10  # frames per registration task: the same split (so the same results) for any --workers


@dataclass
class FitOptions:
    """Settings of `undercloth fit`: model name or path (None = the subject's gender), frame
    selection "a:b:step" over the sequence's frame list, the all-cloth ablation, workers,
    Dask scheduler address, force re-running, strict (stop on an unreadable frame), spec (a data spec
    kind or YAML file used instead of the dataset's own, for ablations of weights and solver settings),
    ablations (toolkit.results.ABLATIONS: the later stages again on the same registrations, after the
    main run, each into its own folder)."""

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
    ablations: tuple[str, ...] = ()

    def __post_init__(self):
        unknown = [a for a in self.ablations if a not in ABLATIONS]
        if unknown:
            raise UnderclothError(f"--ablations {' '.join(unknown)}: unknown; known: {', '.join(ABLATIONS)}")
        if self.all_cloth and "all_cloth" in self.ablations:
            raise UnderclothError("--ablations all_cloth with --all-cloth: the run is all cloth already; "
                                  "drop one of them")


@dataclass
class StageLog:
    """What a stage did: wall seconds, frames (or tasks) fitted by this run and reused from an earlier one,
    warnings, and per frame the points cleaned away and what was done short of the data spec (downgrades)."""

    seconds: float = 0.0
    fitted: int = 0
    reused: int = 0
    warnings: list = field(default_factory=list)
    energies: dict = field(default_factory=dict)
    fit_seconds: list = field(default_factory=list)
    cleaning: dict = field(default_factory=dict)
    downgrades: dict = field(default_factory=dict)


@dataclass
class SequenceJob:
    """One sequence's fit as the stages schedule it: its handle, results layout, model, the frames
    selected and registered, the options and the task runner's keyword arguments."""

    ref: SequenceRef
    layout: ResultsLayout
    model_name: str
    frames: list[int]
    options: FitOptions
    run_kw: dict
    done: list[int] = field(default_factory=list)
    keys: dict = field(default_factory=dict)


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


def spec_argument(spec: str | None) -> str | None:
    """`--spec` as run.json records it: a kind name, or a YAML path made absolute (None: the dataset's kind)."""
    if spec and Path(spec).suffix in (".yaml", ".yml"):
        return str(Path(spec).absolute())
    return spec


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
            if r.get("cleaning"):
                stage.cleaning[f"{r['frame']:06d}"] = r["cleaning"]
                bad = {k: r["cleaning"].get(k, 0) for k in ("nonfinite_points", "far_outliers")}
                if any(bad.values()):
                    stage.warnings.append(f"frame {r['frame']:06d}: dropped {bad['nonfinite_points']} non-finite "
                                          f"points and {bad['far_outliers']} far outliers")
            stage.fitted += 1
            stage.fit_seconds.append(r["seconds"])
            for k, v in r["energies"].items():
                stage.energies.setdefault(k, []).append(v)
    stage.energies = {k: float(np.mean(v)) for k, v in stage.energies.items()}


def _registration(job: SequenceJob, seq) -> StageLog:
    """Stage 1 over the selected frames: key frames, chunks, quality and re-fits (toolkit.tracking);
    job.done becomes the frames registered, job.tracking the run.json record."""
    st, o = StageLog(), job.options
    res, job.tracking = register_sequence(job.ref, job.frames, seq.frames, job.layout, job.model_name,
                                          o.chunk or REGISTRATION_CHUNK, o.force, o.strict, job.run_kw)
    _collect(st, res)
    job.done = [f for f in job.frames if job.layout.registration(f).is_file()]
    if not job.done:
        raise UnderclothError(f"{seq.path}: no frame could be registered; see the warnings above")
    return st


def _segmentation(job: SequenceJob, seq) -> StageLog:
    """Stage 2: the sequence's colour model (or its geometry without colour) here, then every frame's labels;
    the frames whose labels were made without the colours the dataset kind has (`downgrades`)."""
    st, o, spec = StageLog(), job.options, job.ref.spec["segmentation"]
    first = appearance_frame(seq, job.layout, job.done)
    if not o.all_cloth:
        model = cached_model(job.model_name)
        if sequence_appearance(seq, job.layout, job.layout, model, spec, first) is None:
            sequence_geometry(seq, job.layout, job.layout, model, spec, job.done)
    parts = chunks(job.done, math.ceil(len(job.done) / job.run_kw["workers"]))
    res = run_tasks(segment_frames, [(job.ref, c, job.layout, job.model_name, o.all_cloth, o.force, o.strict,
                                      first, job.done) for c in parts],
                    desc="segmentation", sizes=[len(c) for c in parts], unit="frame", **job.run_kw)
    for r in (r for rows in res for r in rows):
        st.reused += bool(r.get("reused"))
        d = r.get("downgrade")
        if d:
            st.downgrades[f"{r['frame']:06d}"] = d
            st.warnings.append(f"frame {r['frame']:06d}: {d['file']}: {d['problem']}; {d['done']}")
    st.fitted = sum(len(rows) for rows in res) - st.reused
    return st


def _fusion(job: SequenceJob, seq, fusion_frames: list[int], layout: ResultsLayout, all_cloth: bool) -> StageLog:
    """Stages 3-4 as one task, into layout (the main run's or an ablation's); none for a single frame: the
    refinement then starts from the registration (said once, by the main run)."""
    st, o = StageLog(), job.options
    if len(job.done) > 1:
        info = run_tasks(build_fusion, [(job.ref, fusion_frames, layout, job.model_name, all_cloth,
                                         o.max_fusion_points, o.force)], desc=_desc(layout, "fusion"),
                         **job.run_kw)[0]
        st.energies = info.get("energies", {})
        st.fitted, st.reused = (0, 1) if info.get("reused") else (1, 0)
    elif layout.ablation is None:
        st.warnings.append("one frame only: no fusion; the detailed body starts from the frame's registration")
        log.warning("%s: one frame only, no fusion; refining from the frame's own registration", seq.path)
    return st


def _refinement(job: SequenceJob, layout: ResultsLayout, all_cloth: bool) -> StageLog:
    """Stage 5 over the registered frames, into layout (the main run's or an ablation's)."""
    st, o = StageLog(), job.options
    parts = chunks(job.done, math.ceil(len(job.done) / (job.run_kw["workers"] * 2)))
    res = run_tasks(refine_frames, [(job.ref, c, layout, job.model_name, all_cloth, len(job.done) > 1,
                                     o.force) for c in parts], desc=_desc(layout, "refinement"),
                    sizes=[len(c) for c in parts], unit="frame", **job.run_kw)
    _collect(st, [r for chunk in res for r in chunk])
    st.reused = len(job.done) - st.fitted
    return st


def _desc(layout: ResultsLayout, stage: str) -> str:
    """A stage's name in the results: 'fusion', or 'all_cloth/fusion' in an ablation's layout (its progress bar,
    its key in provenance.json and run.json)."""
    return stage if layout.ablation is None else f"{layout.ablation}/{stage}"


def _stage_keys(job: SequenceJob, seq) -> dict[str, str]:
    """The key of each stage for this run (toolkit.provenance): spec, model file, frames, scans, flags."""
    o = job.options
    inputs = [file_stamp(seq.scan_path(f)) for f in job.frames] + [file_stamp(seq.path / "init_joints.npz")]
    model = [job.model_name, *file_stamp(resolve_model_path(job.model_name))[1:]]
    return stage_keys(job.ref.spec, model, job.frames, o.chunk or REGISTRATION_CHUNK, inputs, o.all_cloth,
                      o.max_fusion_points)


def _stage_outputs(layout: ResultsLayout) -> dict[str, list[Path]]:
    """What each stage and baseline writes, the ablations' stages too; a stage's outputs include the
    baselines made from them."""
    outputs = {"registration": [layout.method_dir(REGISTRATION)], "segmentation": [layout.labels_dir]}
    for lay in (layout, *map(layout.ablated, ABLATIONS)):
        outputs[_desc(lay, "fusion")] = [lay.method_dir(FUSION)]
        outputs[_desc(lay, "refinement")] = [lay.method_dir(DETAILED)]
    for name, stage in BUILT_ON.items():
        outputs[stage].append(layout.method_dir(name))
        outputs[name] = [layout.method_dir(name)]
    return outputs


def _timed(job: SequenceJob, name: str, stage, *args) -> StageLog:
    """Run stage `name`, timed, once outputs that other settings made are removed."""
    prepare_stage(job.layout.folder, name, job.keys, _stage_outputs(job.layout))
    t0 = time.perf_counter()
    st = stage(*args)
    st.seconds = time.perf_counter() - t0
    return st


def _run_record(job: SequenceJob, seq, stages: dict[str, StageLog], fusion_frames: list[int], t_all: float) -> dict:
    """The content of run.json (the keys of docs/data-layout.md)."""
    spec, options = job.ref.spec, job.options
    previous = _previous_timings(job.layout)
    timings = {k: (previous[k] if v.fitted == 0 and k in previous else v.seconds) for k, v in stages.items()}
    return {
        "subject": seq.subject, "sequence": seq.name, "dataset": job.ref.path,
        "kind": seq.kind, "spec": spec_argument(options.spec), "units": seq.units, "fps": seq.fps,
        "model": job.model_name,
        "settings": {**asdict(options), "weights": spec["weights"],
                     "fusion_refinement_weights": stage_weights(spec, options.all_cloth),
                     "refinement_weights": stage_weights(spec, options.all_cloth, refinement=True),
                     "refine": spec["refine"],
                     "fusion": spec["fusion"], "cleaning": spec["cleaning"]},
        "frames": job.frames, "registered": job.done, "fusion_frames": fusion_frames if len(job.done) > 1 else [],
        "versions": _versions(),
        "timings": timings | {"total": sum(timings.values()), "this_run": time.perf_counter() - t_all},
        "per_frame_seconds": {k: float(np.median(v.fit_seconds)) for k, v in stages.items() if v.fit_seconds},
        "energies": {k: v.energies for k, v in stages.items()},
        "warnings": [w for v in stages.values() for w in v.warnings],
        "fitted": {k: v.fitted for k, v in stages.items()},
        "reused": {k: v.reused for k, v in stages.items()},
        "cleaning": stages["registration"].cleaning,
        "downgrades": stages["segmentation"].downgrades,
        "tracking": job.tracking,
    }


def fit_sequence(seq, out_root: str | Path, options: FitOptions) -> dict:
    """Run the five stages on one sequence and write `run.json`; returns its content. A second run
    into the same results meanwhile stops with an error naming this one."""
    model_name = options.model or seq.dataset.model_name(seq.subject)
    if model_name not in SHIPPED:
        model_name = str(resolve_model_path(model_name).absolute())
    cached_model(model_name)
    job = SequenceJob(SequenceRef.of(seq), ResultsLayout.of(Path(out_root).absolute(), seq.subject, seq.name),
                      model_name, select_frames(seq.frames, options.frames), options,
                      dict(workers=slots(options.workers, options.scheduler), scheduler=options.scheduler))
    job.keys = _stage_keys(job, seq)
    t_all = time.perf_counter()
    log.info("%s/%s: %d frames, model %s, %s", seq.subject, seq.name, len(job.frames), model_name,
             "all cloth" if options.all_cloth else "segmented")
    with run_lock(job.layout.folder):
        stages = {"registration": _timed(job, "registration", _registration, job, seq),
                  "segmentation": _timed(job, "segmentation", _segmentation, job, seq)}
        fusion_frames = sample_frames(job.done, seq.fps, job.ref.spec["fusion"]["sample_period_s"])
        for layout, all_cloth in [(job.layout, options.all_cloth), *((job.layout.ablated(a), True)
                                                                     for a in options.ablations)]:
            stages[_desc(layout, "fusion")] = _timed(job, _desc(layout, "fusion"), _fusion, job, seq, fusion_frames,
                                                     layout, all_cloth)
            stages[_desc(layout, "refinement")] = _timed(job, _desc(layout, "refinement"), _refinement, job, layout,
                                                         all_cloth)
        run = _run_record(job, seq, stages, fusion_frames, t_all)
        job.layout.write_run(run)
    return run


def fit_path(path: str | Path, out: str | Path, options: FitOptions, subject: str | None = None,
             sequence: str | None = None) -> list[dict]:
    """`undercloth fit`: every selected sequence of a dataset root, or the one sequence folder given."""
    ds = Dataset(path, kind=options.spec)
    seqs = ds.sequences(subject, sequence)
    check_cluster(options.scheduler, inputs=[ds.source], outputs=[out])
    return run_concurrently(fit_sequence, [(s, out, options) for s in seqs], options.scheduler,
                            SEQUENCES_AT_ONCE)


def run_baselines(results: str | Path, which: tuple[str, ...] = BASELINES, workers: int = 1,
                  scheduler: str = "local", force: bool = False) -> dict:
    """Write the baselines for every fitted sequence under a results folder (what is there is reused while
    the stage it is made from is: toolkit.provenance); returns frames written per sequence and baseline."""
    written = {}
    for layout in ResultsLayout.runs(Path(results).absolute()):
        run = layout.read_run()
        ds = Dataset(run["dataset"], units=run["units"], kind=run.get("spec"))
        ref = SequenceRef.of(ds.sequence(run["subject"], run["sequence"]))
        frames = run["registered"]
        with run_lock(layout.folder):
            keys = baseline_keys(layout.folder, {name: BUILT_ON[name] for name in which})
            outputs = _stage_outputs(layout)
            for name in which:
                prepare_stage(layout.folder, name, keys, outputs)
                parts = chunks(frames, math.ceil(len(frames) / slots(workers, scheduler)))
                res = run_tasks(baseline_frames, [(ref, c, layout, run["model"], name, force) for c in parts],
                                workers=workers, scheduler=scheduler, desc=name, sizes=[len(c) for c in parts],
                                unit="frame")
                written[f"{run['subject']}/{run['sequence']}/{name}"] = sum(len(r) for r in res)
    return written
