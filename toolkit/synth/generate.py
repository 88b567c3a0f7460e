"""Write a synthetic dataset in the project's layout (docs/data-layout.md) with exact ground truth."""

from __future__ import annotations

import ctypes
import logging
import os
import pickle
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import ExitStack
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from toolkit.body.model import BodyModel, load_model
from toolkit.errors import UnderclothError
from toolkit.io_atomic import output_folder, write_json, write_npy, write_npz
from toolkit.synth.garments import GARMENTS, LAG_TAU_S, MINIMAL, Outfit, clothed_surface, make_outfit
from toolkit.synth.markers import occlusion_mask, place_markers
from toolkit.synth.motion import J
from toolkit.synth.poses import ALL_ACTIONS, trajectory
from toolkit.synth.scanner import HoleModel, ScannerSettings, hole_model, ring_cameras, scan
from toolkit.synth.subject import SUBJECT_MODELS, Rig, Subject, build_rig, make_subject

log = logging.getLogger(__name__)

KINDS = ("buff", "inria")
UNITS_SCALE = {"mm": 1000.0, "m": 1.0}
INIT_JOINT_NOISE_M = 0.005
VISIBLE_FRACTION = 0.76
PATCH_CELL_EDGES = 1.8
FRAME_STREAM = 2
WORKER_SCAN_VERTICES = 1_000_000
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
CLUSTER_CELL_EDGES = np.array([0.5, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.5])
CLUSTER_KEPT = np.array([1.0, 0.77, 0.68, 0.59, 0.51, 0.44, 0.38, 0.32, 0.23, 0.12])


@dataclass
class SynthConfig:
    """Generator settings. garments/actions None = the kind's defaults (its data spec's actions);
    frames None = seconds x fps (fps and units from the data spec); resolution = target scan
    vertices; skin_like: 'auto' (every third subject's upper garment has a skin-like colour), 'all'
    or 'none'; models: gender -> model name or path; workers: processes making frames (None = the
    cores this process may use, fewer for small jobs; the output does not depend on it);
    subject_model: 'in_model' (shape and skinning of the fitting model) or 'out_of_model' (a personal
    shape outside its shape space, posed by another rig: see toolkit.synth.subject)."""

    out: Path
    kind: str = "buff"
    subjects: int = 1
    garments: list[str] | None = None
    actions: list[str] | None = None
    frames: int | None = None
    seconds: float = 2.0
    resolution: int = 100_000
    seed: int = 0
    skin_like: str = "auto"
    noise_mm: float = 1.0
    start_frame: int = 1
    models: dict = field(default_factory=dict)
    workers: int | None = None
    subject_model: str = "in_model"


def _check(cfg: SynthConfig) -> None:
    if cfg.kind not in KINDS:
        raise UnderclothError(f"{cfg.out}: unknown dataset kind {cfg.kind!r}; use buff or inria")
    known_g = GARMENTS["buff"] + GARMENTS["inria"] + MINIMAL
    for g in cfg.garments or ():
        if g not in known_g:
            raise UnderclothError(f"{cfg.out}: unknown synthetic garment {g!r}; choose from {', '.join(known_g)}")
    for a in cfg.actions or ():
        if a not in ALL_ACTIONS:
            raise UnderclothError(f"{cfg.out}: unknown synthetic action {a!r}; choose from {', '.join(ALL_ACTIONS)}")
    if cfg.subject_model not in SUBJECT_MODELS:
        raise UnderclothError(f"{cfg.out}: subject model must be one of {', '.join(SUBJECT_MODELS)}, "
                              f"got {cfg.subject_model!r}")
    if cfg.skin_like not in ("auto", "all", "none"):
        raise UnderclothError(f"{cfg.out}: skin_like must be auto, all or none, got {cfg.skin_like!r}")
    if cfg.subjects < 1 or cfg.resolution < 1000 or (cfg.frames is not None and cfg.frames < 1):
        raise UnderclothError(f"{cfg.out}: need at least 1 subject, 1 frame and a resolution >= 1000")
    if cfg.workers is not None and cfg.workers < 1:
        raise UnderclothError(f"{cfg.out}: workers must be at least 1, got {cfg.workers}")


def frame_count(cfg: SynthConfig, fps: float) -> int:
    """Frames per sequence: cfg.frames, else cfg.seconds at fps (at least 1)."""
    return cfg.frames if cfg.frames is not None else max(1, int(round(cfg.seconds * fps)))


def default_workers(scan_vertices: int) -> int:
    """Worker processes for making `scan_vertices` scan vertices in all: the cores this process may
    run on, but one per WORKER_SCAN_VERTICES at most (starting a worker costs about a second)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, scan_vertices // WORKER_SCAN_VERTICES))


def subdivision_level(n_base: int, resolution: int) -> int:
    """Edge-split level so the visible part of the subdivided body has about `resolution` vertices."""
    return max(1, int(np.ceil(np.sqrt(resolution / (VISIBLE_FRACTION * n_base)))))


def cluster_cell(n_fine: int, edge: float, resolution: int) -> float:
    """Vertex-clustering cell (m, 0 = none) that brings the visible part of an n_fine-vertex surface
    with median edge `edge` (m) to about `resolution` vertices (measured kept fractions per cell size)."""
    ratio = resolution / (VISIBLE_FRACTION * n_fine)
    if ratio >= 0.97:
        return 0.0
    return float(np.interp(ratio, CLUSTER_KEPT[::-1], CLUSTER_CELL_EDGES[::-1])) * edge


def gender_of(index: int) -> str:
    """Genders alternate female, male, ..."""
    return ("female", "male")[index % 2]


def _write_ply(path: Path, V, F, colors=None) -> None:
    from toolkit.scan import write_ply

    write_ply(path, np.asarray(V, dtype=np.float32), faces=F, colors=colors)


@dataclass
class SequencePlan:
    """Everything needed to render one sequence's frames."""

    subject: Subject
    rig: Rig
    model: BodyModel
    code: str
    action: str
    seed: tuple


def _posed_track(model: BodyModel, subject: Subject, pose: np.ndarray, trans: np.ndarray, fps: float):
    """Posed ground-truth bodies (T, N, 3) (by the subject's own skinning), joints (T, 24, 3) with the feet kept on the floor (y = 0),
    and their lagged copies (exponential smoothing with time constant LAG_TAU_S)."""
    verts, joints = [], []
    for p, tr in zip(pose, trans):
        v, j = subject.skinning.pose(model, p, tr, subject.beta, subject.template)
        verts.append(v)
        joints.append(j)
    verts, joints = np.stack(verts), np.stack(joints)
    floor = verts[:, :, 1].min(axis=1)
    verts[:, :, 1] -= floor[:, None]
    joints[:, :, 1] -= floor[:, None]
    alpha = 1 - np.exp(-1.0 / (fps * LAG_TAU_S))
    lag_v, lag_j = verts.copy(), joints.copy()
    for k in range(1, verts.shape[0]):
        lag_v[k] = lag_v[k - 1] + alpha * (verts[k] - lag_v[k - 1])
        lag_j[k] = lag_j[k - 1] + alpha * (joints[k] - lag_j[k - 1])
    return verts, joints, lag_v, lag_j


def _spin_rates(pose: np.ndarray, fps: float) -> np.ndarray:
    """Root angular speed (T,) rad/s."""
    R = Rotation.from_rotvec(pose[:, 0])
    if len(R) < 2:
        return np.zeros(len(R))
    d = (R[1:] * R[:-1].inv()).magnitude() * fps
    return np.concatenate([d[:1], d])


@dataclass
class FrameJob:
    """What every frame of one sequence needs (built once, shared by the worker processes): the rig,
    outfit, hole model and scanner settings, the posed and lagged tracks (T, Nb, 3), pose (T, 24, 3),
    posed and lagged pelvis (T, 3), root spin rates (T,), the base faces (Fb, 3), unit scale, fps,
    output folders, sequence name, first frame number and the seed the frames' randomness comes from."""

    rig: Rig
    outfit: Outfit
    hole: HoleModel
    settings: ScannerSettings
    verts: np.ndarray
    lag_v: np.ndarray
    pose: np.ndarray
    pelvis: np.ndarray
    lag_pelvis: np.ndarray
    spin: np.ndarray
    base_faces: np.ndarray
    scale: float
    fps: float
    sdir: Path
    gdir: Path
    seq: str
    start_frame: int
    seed: tuple


def write_frame(job: FrameJob, k: int) -> int:
    """Simulate and write frame k of a sequence (scan, ground-truth body, labels); its randomness
    comes from (seed, k) alone, so frames can be made in any order or process. Returns the scan's
    vertex count."""
    rng = np.random.default_rng([*job.seed, k])
    t = k / job.fps
    surf = clothed_surface(job.rig, job.outfit, job.verts[k], job.lag_v[k], job.pose[k], job.pelvis[k],
                           job.lag_pelvis[k], t, job.spin[k])
    frame = scan(surf, job.rig, job.hole, job.settings, rng, t)
    num = f"{job.start_frame + k:06d}"
    _write_ply(job.sdir / f"{job.seq}.{num}.ply", frame.vertices * job.scale, frame.faces, frame.colors)
    _write_ply(job.gdir / f"{job.seq}.{num}.ply", job.verts[k] * job.scale, job.base_faces)
    write_npy(job.gdir / f"labels.{num}.npy", frame.labels.astype(np.int8))
    return frame.vertices.shape[0]


_WORKER_JOB: dict = {}


def _worker_init() -> None:
    """Worker processes keep BLAS to one thread (the workers share the cores) and, with glibc, keep
    freed memory for reuse: every frame allocates the same large temporaries, and handing them back
    to the system costs a page fault per page on the next frame."""
    threadpool_limits(limits=1, user_api="blas")
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    libc.mallopt(M_MMAP_THRESHOLD, 32 << 20)
    libc.mallopt(M_TRIM_THRESHOLD, 1 << 30)


def _worker_frame(job_path: str, k: int) -> int:
    """write_frame in a worker process, loading the sequence's job file once per sequence."""
    if _WORKER_JOB.get("path") != job_path:
        with open(job_path, "rb") as fh:
            _WORKER_JOB.update(path=job_path, job=pickle.load(fh))
    return write_frame(_WORKER_JOB["job"], k)


def _run_frames(job: FrameJob, n_frames: int, pool, desc: str, progress: bool) -> list[int]:
    """Write all frames of a job, in this process or on the pool; returns scan vertex counts (T,)."""
    bar = tqdm(total=n_frames, desc=desc, unit="frame", disable=not progress, leave=False)
    with bar:
        if pool is None or n_frames < 2:
            counts = []
            for k in range(n_frames):
                counts.append(write_frame(job, k))
                bar.update()
            return counts
        with tempfile.TemporaryDirectory(prefix="undercloth-synth-") as tmp:
            path = str(Path(tmp) / "job.pkl")
            with open(path, "wb") as fh:
                pickle.dump(job, fh, protocol=pickle.HIGHEST_PROTOCOL)
            futures = {pool.submit(_worker_frame, path, k): k for k in range(n_frames)}
            counts = [0] * n_frames
            for fut in as_completed(futures):
                counts[futures[fut]] = fut.result()
                bar.update()
            return counts


def generate_sequence(cfg: SynthConfig, spec: dict, plan: SequencePlan, root: Path, progress: bool = True,
                      pool=None) -> dict:
    """Write one sequence's scans, ground-truth bodies, labels (and markers, initial joints for
    INRIA-like data), its frames on `pool` (a process pool) when given; returns a summary (frames,
    mean scan vertices, seconds)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(list(plan.seed))
    subject, rig, model = plan.subject, plan.rig, plan.model
    scale = UNITS_SCALE[spec["units"]]
    fps = float(spec["fps"])
    n_frames = frame_count(cfg, fps)
    sid = subject.name
    index = int(sid) - 1 if sid.isdigit() else 0
    skin_like = cfg.skin_like == "all" or (cfg.skin_like == "auto" and index % 3 == 2)
    outfit = make_outfit(plan.code, rig, subject, rng, skin_like)
    pose, trans = trajectory(plan.action, n_frames, fps, rng, rig.joints)
    verts, joints, lag_v, lag_j = _posed_track(model, subject, pose, trans, fps)
    hole = hole_model(rig, rng)
    edge = np.median(np.linalg.norm(rig.rest[rig.faces[:, 0]] - rig.rest[rig.faces[:, 1]], axis=1))
    cell = cluster_cell(rig.n_fine, edge, cfg.resolution)
    settings = ScannerSettings(noise_m=cfg.noise_mm / 1000.0, colour=bool(spec["colour"]),
                               cameras=ring_cameras(8, rng), cell_m=cell, patch_cell_m=PATCH_CELL_EDGES * max(edge, cell))
    seq = f"{plan.code}_{plan.action}"
    job = FrameJob(rig=rig, outfit=outfit, hole=hole, settings=settings, verts=verts, lag_v=lag_v, pose=pose,
                   pelvis=joints[:, J["pelvis"]], lag_pelvis=lag_j[:, J["pelvis"]], spin=_spin_rates(pose, fps),
                   base_faces=model.f, scale=scale, fps=fps, sdir=root / "sequences" / sid / seq,
                   gdir=root / "ground_truth" / sid / seq, seq=seq, start_frame=cfg.start_frame,
                   seed=(*plan.seed, FRAME_STREAM))
    counts = _run_frames(job, n_frames, pool, f"{sid}/{seq}", progress)
    if cfg.kind == "inria":
        idx, names = place_markers(subject.template, rig.joints, model.weights)
        pos = verts[:, idx] * scale
        pos[occlusion_mask(n_frames, idx.size, fps, rng)] = np.nan
        write_npz(job.gdir / "markers.npz", positions=pos, names=names)
        noisy = joints + rng.normal(0, INIT_JOINT_NOISE_M, joints.shape)
        write_npz(job.sdir / "init_joints.npz", positions=noisy * scale)
    return {"subject": sid, "sequence": seq, "frames": n_frames, "scan_vertices_mean": float(np.mean(counts)),
            "scan_vertices_min": int(np.min(counts)), "scan_vertices_max": int(np.max(counts)),
            "seconds": time.perf_counter() - t0}


def prepare_subject(cfg: SynthConfig, index: int, cache: dict) -> tuple[Subject, Rig, BodyModel]:
    """Create subject `index` (name 00001, 00002, ...) with its body model and subdivided rig."""
    gender = gender_of(index)
    name = cfg.models.get(gender, gender)
    if name not in cache:
        cache[name] = load_model(name)
    model = cache[name]
    rng = np.random.default_rng([cfg.seed, index])
    subject = make_subject(model, f"{index + 1:05d}", gender, rng, cfg.subject_model)
    rig = build_rig(model, subject, subdivision_level(model.n_vertices, cfg.resolution))
    return subject, rig, model


def generate(cfg: SynthConfig, progress: bool = True) -> list[dict]:
    """Write the whole dataset: dataset.json, per subject the rest-pose ground truth, and every
    garment x action sequence. Returns per-sequence summaries."""
    from toolkit.specs import load_spec

    _check(cfg)
    spec = load_spec(cfg.kind)
    root = output_folder(cfg.out)
    garments = cfg.garments or list(GARMENTS[cfg.kind])
    actions = cfg.actions or [a for a in spec["actions"] if a in ALL_ACTIONS]
    cache: dict = {}
    summaries = []
    subjects = {}
    total = frame_count(cfg, float(spec["fps"])) * cfg.subjects * len(garments) * len(actions)
    workers = min(cfg.workers or default_workers(total * cfg.resolution), total)
    with ExitStack() as stack:
        stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
        pool = None
        if workers > 1:
            pool = stack.enter_context(ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                                           initializer=_worker_init))
        for i in range(cfg.subjects):
            subject, rig, model = prepare_subject(cfg, i, cache)
            subjects[subject.name] = {"gender": subject.gender}
            _write_ply(root / "ground_truth" / subject.name / f"{subject.name}_minimal.ply",
                       subject.template * UNITS_SCALE[spec["units"]], model.f)
            for gi, code in enumerate(garments):
                for ai, action in enumerate(actions):
                    plan = SequencePlan(subject, rig, model, code, action, (cfg.seed, i, gi, ai, 1))
                    summary = generate_sequence(cfg, spec, plan, root, progress, pool)
                    log.info("%s/%s_%s: %d frames, %.0f scan vertices on average, %.1f s", subject.name, code,
                             action, summary["frames"], summary["scan_vertices_mean"], summary["seconds"])
                    summaries.append(summary)
    meta = {"kind": cfg.kind, "units": spec["units"], "fps": spec["fps"], "subjects": subjects}
    if cfg.subject_model != "in_model":
        meta["subject_model"] = cfg.subject_model
    write_json(root / "dataset.json", meta)
    return summaries
