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

from dataclasses import dataclass
from typing import Callable

import numpy as np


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
    from toolkit.executor import chunks as split

    parts = split(frames, chunk)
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
    """Re-fit a run of consecutive frames (their current fits `fits`, each with `.energies["total"]`)
    forward from `before` (the fit of the frame before the run) and backward from `after` (the fit after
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
        name = min(sweeps, key=lambda n: sweeps[n][k].energies["total"])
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
