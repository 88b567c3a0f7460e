"""Baselines written beside the method's bodies, so every table can show them.

- `naive`: the model fitted to the whole scan as if naked: the parametric body
  M(beta_k, theta_k) of the all-skin registration (too fat by the clothing); for
  untextured data, registered as cloth, an all-skin fit from the registration.
- `visible_skin` (supplementary 3.3): the model fitted to the skin-labelled
  points only, no clothing terms; it goes wrong where skin is occluded.

Both read the registration and labels of a finished `undercloth fit` run and
write `<out>/<subject>/<seq>/<baseline>/<seq>.<NNNNNN>.ply` (+ .npz).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from toolkit.datasets import Dataset
from toolkit.executor import chunks, run_tasks, slots
from toolkit.pipeline import SequenceRef, cached_model, frame_labels
from toolkit.results import ResultsLayout

BASELINES = ("naive", "visible_skin")


def _write_parametric(npz: Path, fit, model, units: str) -> None:
    """Save a fit with its free-form detail dropped: the model's own shape M(beta, theta)."""
    from dataclasses import replace

    from toolkit.body.lbs import pose_body

    rest = model.rest_shape(fit.beta)
    posed = pose_body(model, fit.pose, fit.trans, fit.beta).vertices
    replace(fit, T_Est=rest, vertices=posed).save(npz, units=units)


def baseline_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, which: str,
                    force: bool) -> list[dict]:
    """Task: one baseline's bodies for consecutive frames of a fitted sequence."""
    from toolkit.fit.frame import FrameFit, fit_frame

    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    done = []
    for frame in frames:
        npz, reg_path = layout.frame_file(which, frame), layout.registration(frame)
        if (layout.is_done(which, frame) and not force) or not reg_path.is_file():
            continue
        reg = FrameFit.load(reg_path)
        if which == "naive" and spec["colour"]:
            _write_parametric(npz, reg, model, seq.units)
            done.append(frame)
            continue
        scan = seq.load_scan(frame, clean=True)
        if which == "naive":
            # untextured scans are registered as cloth, so the as-if-naked fit is made here
            labels, weights = None, spec["weights"]
        else:
            labels = frame_labels(layout, frame, scan)
            if not np.any(labels == 0):
                labels = np.zeros_like(labels)
            weights = {**spec["weights"], "outside": 0.0, "fit": 0.0}
        fit = fit_frame(scan, model, labels=labels, weights=weights, init=reg, settings=spec["solver"])
        _write_parametric(npz, fit, model, seq.units)
        done.append(frame)
    return done


def run_baselines(results: str | Path, which: tuple[str, ...] = BASELINES, workers: int = 1,
                  scheduler: str = "local", force: bool = False) -> dict:
    """Write the baselines for every fitted sequence under a results folder; returns frames per sequence."""
    written = {}
    for layout in ResultsLayout.runs(Path(results).absolute()):
        run = layout.read_run()
        ds = Dataset(run["dataset"], units=run["units"], kind=run.get("spec"))
        ref = SequenceRef.of(ds.sequence(run["subject"], run["sequence"]))
        frames = run["registered"]
        for name in which:
            items = [(ref, c, layout, run["model"], name, force)
                     for c in chunks(frames, math.ceil(len(frames) / slots(workers, scheduler)))]
            res = run_tasks(baseline_frames, items, workers=workers, scheduler=scheduler, desc=name)
            written[f"{run['subject']}/{run['sequence']}/{name}"] = sum(len(r) for r in res)
    return written
