"""Baselines written beside the method's bodies, so every table can show them; both are stage 1's fit
(toolkit.fit.stages.register_frame) with other labels and weights, warm-started from the registration.

- `naive`: the model fitted to the whole scan as if naked: the parametric body M(beta_k, theta_k) of the
  all-skin registration (too fat by the clothing); for untextured data, registered as cloth, an
  all-skin fit from the registration.
- `visible_skin` (supplementary 3.3): the model fitted to the skin-labelled points only, no clothing
  terms (l_outside = l_fit = 0); it goes wrong where skin is occluded.

Both read the registration (and visible_skin the labels) of a finished `undercloth fit` run and write
`<out>/<subject>/<seq>/<baseline>/<seq>.<NNNNNN>.ply` (+ .npz), reused only while the stage they are made
from is (toolkit.provenance).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from toolkit.body.lbs import pose_body
from toolkit.datasets import SequenceRef
from toolkit.executor import ticking
from toolkit.fit.frame import FrameFit
from toolkit.fit.stages import register_frame
from toolkit.results import ResultsLayout
from toolkit.tasks import cached_model, cleaned_scan, frame_labels, intact_fit

BUILT_ON = {"naive": "registration", "visible_skin": "segmentation"}  # the stage whose outputs each is made from
BASELINES = tuple(BUILT_ON)


def parametric(fit: FrameFit, model) -> FrameFit:
    """A fit with its free-form detail dropped: the model's own shape M(beta, theta)."""
    posed = pose_body(model, fit.pose, fit.trans, fit.beta).vertices
    return replace(fit, T_Est=model.rest_shape(fit.beta), vertices=posed)


def fit_naive(scan, model, spec: dict, registration: FrameFit) -> FrameFit:
    """The naive baseline of a frame: the textured scan's all-skin registration as it is; an untextured scan,
    registered as cloth, fitted again with every point skin."""
    if spec["colour"]:
        return registration
    return register_frame(scan, model, spec["weights"], spec["solver"], previous=registration)


def fit_visible_skin(scan, model, spec: dict, registration: FrameFit, labels: np.ndarray) -> FrameFit:
    """The visible-skin baseline of a frame: the skin-labelled points only (every point when none is skin),
    l_outside = l_fit = 0."""
    if not np.any(labels == 0):
        labels = np.zeros_like(labels)
    weights = {**spec["weights"], "outside": 0.0, "fit": 0.0}
    return register_frame(scan, model, weights, spec["solver"], labels, previous=registration)


def baseline_frames(ref: SequenceRef, frames: list[int], layout: ResultsLayout, model_name: str, which: str,
                    force: bool) -> list[int]:
    """Task: one baseline's bodies for consecutive frames of a fitted sequence: the frames written."""
    seq = ref.open()
    model, spec = cached_model(model_name), ref.spec
    done = []
    for frame in ticking(frames):
        reg_path, path = layout.registration(frame), layout.frame_file(which, frame)
        finished = layout.is_done(which, frame) and not force and intact_fit(path) is not None
        if finished or not reg_path.is_file():
            continue
        reg = FrameFit.load(reg_path)
        scan = None if which == "naive" and spec["colour"] else cleaned_scan(seq, layout, frame)
        if which == "naive":
            fit = fit_naive(scan, model, spec, reg)
        else:
            fit = fit_visible_skin(scan, model, spec, reg, frame_labels(layout, frame, scan))
        parametric(fit, model).save(path, units=seq.units)
        done.append(frame)
    return done
