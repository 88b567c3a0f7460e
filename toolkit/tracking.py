"""Tracking a sequence without cold restarts: the order frames are registered in, and the re-fit of
frames much worse than their neighbours.

Registration splits the selected frames into chunks of consecutive frames (tasks that run in parallel).
Only the sequence's first frame starts cold: the first frame of every chunk (its key frame) is
registered before any chunk, one key after another, each warm-started from the previous key's fit
through `bridges` (frames of the sequence between the two keys, every `bridge_step`-th, fitted with the
globals only and not kept), so that no warm start spans more than `bridge_step` frames of motion. Then
every chunk is filled from its key frame, in parallel. The split depends on the frames and the chunk
size only, so the results are the same for any number of workers or a cluster.

After registration every frame has a quality measure (toolkit.fit.quality); the frames much worse
than their neighbours form runs of consecutive frames, and each run is re-fitted from both sides
(`refit_run`): forward from the fit before it and backward from the fit after it, keeping for every
frame the fit of lowest energy.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from toolkit.baselines import BASELINES
from toolkit.errors import UnderclothError
from toolkit.executor import chunks, run_tasks, tick, ticking
from toolkit.fit.frame import FrameFit
from toolkit.fit.landmarks import sequence_landmarks
from toolkit.fit.quality import outliers
from toolkit.results import ABLATIONS, REGISTRATION
from toolkit.tasks import (Registered, cached_model, cleaned_scan, frame_quality_of, intact_fit, register_and_save,
                           register_chunk, register_scan)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Plan:
    """The registration order of a sequence's selected frames: keys (K,) the first frame of every chunk;
    bridges (K lists) the frames fitted coarsely on the way from key k-1 to key k (none for the first);
    chunks (K lists) the chunks, chunk k starting with key k."""

    keys: list[int]
    bridges: list[list[int]]
    chunks: list[list[int]]


def plan(frames: list[int], sequence_frames: list[int], chunk: int, bridge_step: int) -> Plan:
    """The Plan of the selected frames (sorted frame numbers) in chunks of `chunk` frames, with bridge
    frames from sequence_frames (the sequence's whole frame list) every bridge_step frames back from each
    key towards the previous one (0 = no bridge: a key starts straight from the previous key)."""
    parts = chunks(frames, chunk)
    keys = [c[0] for c in parts]
    positions = {f: i for i, f in enumerate(sequence_frames)}
    bridges = [[]]
    for prev, key in zip(keys, keys[1:]):
        between = sequence_frames[positions[prev] + 1:positions[key]]
        bridges.append(between[::-1][bridge_step - 1::bridge_step][::-1] if bridge_step > 0 else [])
    return Plan(keys=keys, bridges=bridges, chunks=parts)


def bad_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive True entries of flags (F,) as (first, last) positions, inclusive."""
    f = np.concatenate([[False], np.asarray(flags, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(f.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def refit_run(frames: list[int], fits: list, before, after, fit_from: Callable) -> tuple[list, list[str]]:
    """Re-fit a run of consecutive frames (their current registrations `fits`, each with its
    `.quality["energy"]`) forward from `before` (the fit of the frame before the run) and backward from `after` (the fit after
    it); None on a side (the run touches an end of the sequence) skips that sweep, which would repeat
    the frame's own start. fit_from(frame, init) fits one frame from init. Returns (kept fits, how each
    was obtained: 'kept', 'forward' or 'backward'), for every frame the lowest total energy."""
    sweeps = {"kept": fits}
    if before is not None:
        sweeps["forward"] = _sweep(frames, before, fit_from)
    if after is not None:
        sweeps["backward"] = _sweep(frames[::-1], after, fit_from)[::-1]
    kept, how = [], []
    for k in range(len(frames)):
        name = min(sweeps, key=lambda n: sweeps[n][k].quality["energy"])
        kept.append(sweeps[name][k])
        how.append(name)
    return kept, how


def _sweep(frames: list[int], start, fit_from: Callable) -> list:
    """Fits of frames in the order given, the first from start, each next from the previous one."""
    out, prev = [], start
    for frame in frames:
        prev = fit_from(frame, prev)
        out.append(prev)
    return out


def register_keys(ref, plan_: Plan, layout, model_name: str, force: bool, strict: bool) -> list[dict]:
    """Stage 1, first task: the key frames one after another, each from the previous key's fit through
    its bridge frames (the first key cold, or from given joints); summaries like register_chunk's."""

    seq, model = ref.open(), cached_model(model_name)
    joints = sequence_landmarks(seq, ref.spec)
    results, prev = [], None
    for key, bridge in zip(plan_.keys, plan_.bridges):
        reused = intact_fit(layout.registration(key)) if layout.is_done(REGISTRATION, key) and not force else None
        if reused is not None:
            prev = reused
            results.append({"frame": key, "reused": True})
            tick(1 + len(bridge))
            continue
        for frame in ticking(bridge if prev is not None else []):
            try:
                scan = seq.load_scan(frame, clean=True)
            except UnderclothError as exc:
                log.warning("bridge frame %06d left out: %s", frame, exc)
                continue
            prev = register_scan(seq, frame, scan, model, ref.spec, prev, joints, coarse=True).fit
        summary, reg = register_and_save(seq, key, model, ref.spec, prev, joints, layout, strict)
        results.append(summary)
        prev = reg.fit if reg is not None else prev
        tick()
    return results


def measure_frames(ref, frames: list[int], layout) -> list[dict]:
    """Quality measures of finished registrations (frames registered by an earlier run that recorded none)."""
    seq = ref.open()
    return [{"frame": f, "quality": frame_quality_of(ref.spec, cleaned_scan(seq, layout, f),
                                                     FrameFit.load(layout.registration(f)))} for f in ticking(frames)]


def refit_frames(ref, frames: list[int], quality: list[dict], before: int | None, after: int | None, layout,
                 model_name: str) -> list[dict]:
    """Re-fit task: a run of bad frames (their quality measures) from the registrations of the frames
    before and after it (refit_run); writes the fits that replace the old ones. [{frame, how, quality}]."""
    seq, model = ref.open(), cached_model(model_name)
    joints = sequence_landmarks(seq, ref.spec)

    def load(frame):
        return FrameFit.load(layout.registration(frame))

    def side(frame):
        return None if frame is None else Registered(frame, load(frame), {}, "kept")

    def fit_from(frame, init):
        reg = register_scan(seq, frame, cleaned_scan(seq, layout, frame), model, ref.spec, init.fit, joints)
        tick()
        return reg

    old = [Registered(f, load(f), q, "kept") for f, q in zip(frames, quality)]
    kept, how = refit_run(frames, old, side(before), side(after), fit_from)
    for reg, h in zip(kept, how):
        if h != "kept":
            reg.fit.save(layout.registration(reg.frame), units=seq.units)
    return [{"frame": r.frame, "how": h, "quality": r.quality} for r, h in zip(kept, how)]


def register_sequence(ref, frames: list[int], sequence_frames: list[int], layout, model_name: str, chunk: int,
                      force: bool, strict: bool, kw: dict) -> tuple[list[dict], dict]:
    """Stage 1 of a sequence: the key frames, then the chunks from them in parallel, then the quality of
    every frame and the re-fit of the runs of bad frames. Returns (the frames' summaries, the run.json
    `tracking` record: keys, cold_starts, per_frame {frame: quality and how its registration started},
    refitted {frame: how: kept, forward or backward}, bad_frames). kw: run_tasks' workers and scheduler."""
    settings = ref.spec["tracking"]
    p = plan(frames, sequence_frames, chunk, int(settings["bridge_step"]))
    results = run_tasks(register_keys, [(ref, p, layout, model_name, force, strict)], desc="key frames",
                        sizes=[len(p.keys) + sum(map(len, p.bridges))], unit="frame", **kw)[0]
    filled = [c for c in p.chunks if len(c) > 1]
    for rows in run_tasks(register_chunk, [(ref, c, layout, model_name, force, strict) for c in filled],
                          desc="registration", sizes=[len(c) - 1 for c in filled], unit="frame", **kw):
        results += rows
    previous = (layout.read_run() or {}).get("tracking", {}) if not force else {}
    per_frame = _per_frame(ref, frames, layout, results, previous, kw)
    fresh = {r["frame"] for r in results if "quality" in r}
    refitted = {int(f): h for f, h in previous.get("refitted", {}).items() if int(f) not in fresh}
    replaced = _refit_rounds(ref, frames, per_frame, refitted, layout, model_name, settings, kw)
    invalidate(layout, replaced)
    scores = _scores(frames, per_frame)
    return results, {"keys": p.keys, "cold_starts": [f for f in frames if per_frame.get(f, {}).get("start") == "cold"],
                     "per_frame": {str(f): per_frame[f] for f in frames if f in per_frame},
                     "refitted": {str(f): h for f, h in sorted(refitted.items())},
                     "bad_frames": [f for f, bad in zip(frames, outliers(scores, settings)) if bad]}


def _scores(frames: list[int], per_frame: dict) -> np.ndarray:
    """(F,) quality scores of frames in order, NaN where a frame has no registration."""
    return np.array([per_frame[f]["score"] if f in per_frame else np.nan for f in frames])


def _refit_rounds(ref, frames: list[int], per_frame: dict, refitted: dict, layout, model_name: str, settings: dict,
                  kw: dict) -> list[int]:
    """Re-fit the runs of outlier frames not tried before, in rounds (`refit_rounds`: once a bad stretch
    is mended, the sequence's median may show more); per_frame and refitted {frame: how} are updated.
    Returns the frames whose registration was replaced."""
    replaced = []
    for _ in range(int(settings["refit_rounds"])):
        done = np.array([f in per_frame for f in frames])
        items = []
        for i, j in bad_runs(outliers(_scores(frames, per_frame), settings) & ~np.isin(frames, list(refitted))):
            run = frames[i:j + 1]
            before = frames[i - 1] if i > 0 and done[i - 1] else None
            after = frames[j + 1] if j + 1 < len(frames) and done[j + 1] else None
            items.append((ref, run, [per_frame[f] for f in run], before, after, layout, model_name))
        if not items:
            break
        sweeps = [len(item[1]) * ((item[3] is not None) + (item[4] is not None)) for item in items]
        for rows in run_tasks(refit_frames, items, desc="re-fit", sizes=sweeps, unit="fit", **kw):
            for r in rows:
                refitted[r["frame"]] = r["how"]
                if r["how"] != "kept":
                    per_frame[r["frame"]] = {**r["quality"], "start": per_frame[r["frame"]]["start"]}
                    replaced.append(r["frame"])
    return replaced


def _per_frame(ref, frames: list[int], layout, results: list[dict], previous: dict, kw: dict) -> dict:
    """{frame: quality measures and start} of every registered frame: from this run's summaries, else
    the previous run.json, else measured now."""
    stored = {int(f): q for f, q in previous.get("per_frame", {}).items()}
    fresh = {r["frame"]: {**r["quality"], "start": r["start"]} for r in results if "quality" in r}
    done = [f for f in frames if layout.registration(f).is_file()]
    missing = [f for f in done if f not in fresh and f not in stored]
    measured = {}
    if missing:
        parts = chunks(missing, -(-len(missing) // max(1, kw.get("workers", 1))))
        for rows in run_tasks(measure_frames, [(ref, c, layout) for c in parts], desc="quality",
                              sizes=[len(c) for c in parts], unit="frame", **kw):
            measured.update({r["frame"]: {**r["quality"], "start": "unknown"} for r in rows})
    merged = {**stored, **measured, **fresh}
    return {f: merged[f] for f in done}


def invalidate(layout, frames: list[int]) -> None:
    """Remove what the later stages made from the old registrations of frames (re-fitted now): their
    labels, posed fusion meshes, detailed and baseline bodies, and the fusion mesh, the ablations' too
    (toolkit.results.ABLATIONS), so the next stages redo them."""
    paths = [layout.labels(f) for f in frames]
    paths += [layout.frame_file(m, f, ext) for m in BASELINES for f in frames for ext in ("npz", "ply")]
    for lay in (layout, *map(layout.ablated, ABLATIONS)) if frames else ():
        paths += [lay.fusion_mesh] + [p for f in frames for p in (lay.posed_fusion(f), lay.detailed(f),
                                                                   lay.detailed(f, "ply"))]
    for path in paths:
        path.unlink(missing_ok=True)
