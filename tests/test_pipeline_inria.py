"""The pipeline on INRIA-like data: untextured scans in wide clothing, poses from given landmarks."""

import numpy as np
import pytest

from eval.inria import evaluate_inria
from eval.layout import discover_methods, select_methods
from eval.metrics import surface_error
from toolkit.body import load_model
from toolkit.datasets import Dataset
from toolkit.fit.frame import FrameFit
from toolkit.pipeline import FitOptions, fit_path
from toolkit.scan import read_mesh
from toolkit.synth.generate import SynthConfig, generate

pytestmark = pytest.mark.slow

SEQ = "wide_walk"


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("inria")
    generate(SynthConfig(out=root, kind="inria", subjects=1, garments=["wide"], actions=["walk"], frames=24,
                         resolution=20_000, seed=5, models={"female": "test", "male": "test"}), progress=False)
    out = tmp_path_factory.mktemp("out")
    fit_path(root, out, FitOptions(model="test", frames="0:24:8", workers=2))
    return Dataset(root), out / "00001" / SEQ


def test_every_frame_takes_its_pose_from_its_landmarks(fitted):
    ds, out = fitted
    seq, model = ds.sequence("00001", SEQ), load_model("test")
    joints = seq.init_joints()
    moved = np.linalg.norm(joints[seq.frame_index(seq.frames[16])] - joints[seq.frame_index(seq.frames[0])],
                           axis=1).max()
    assert moved > 0.05  # the legs move: a pose held from the first frame would be far off
    for frame in seq.frames[0:24:8]:
        reg = FrameFit.load(out / "registration" / f"{SEQ}.{frame:06d}.npz")
        err = np.linalg.norm(model.J_regress(reg.vertices) - joints[seq.frame_index(frame)], axis=1)
        assert np.median(err) < 0.03, (frame, err)


def test_body_stays_inside_the_wide_clothing(fitted):
    ds, out = fitted
    seq = ds.sequence("00001", SEQ)
    for frame in seq.frames[0:24:8]:
        gt_V, gt_F = seq.gt_body(frame)
        V, F = read_mesh(out / "detailed" / f"{SEQ}.{frame:06d}.ply")
        assert surface_error(gt_V, gt_F, V * ds.scale, F).forward.mean < 25.0


def test_landmark_errors_are_finite_and_small(fitted):
    ds, out = fitted
    methods = select_methods(discover_methods(out.parent.parent), ["detailed"])
    res = evaluate_inria(ds, methods, progress=False)
    assert res and np.isfinite(res[0].mean())
    assert res[0].mean() < 60.0


def test_skin_is_found_without_colour(fitted):
    """Labels from geometry and time: most points labelled skin are skin, and much of the bare skin is found."""
    ds, out = fitted
    seq = ds.sequence("00001", SEQ)
    tp = fp = fn = 0
    for frame in seq.frames[0:24:8]:
        got, gt = np.load(out / "labels" / f"labels.{frame:06d}.npy") == 0, seq.gt_labels(frame) == 0
        tp, fp, fn = tp + (got & gt).sum(), fp + (got & ~gt).sum(), fn + (~got & gt).sum()
        conf = np.load(out / "labels" / f"skin_confidence.{frame:06d}.npy")
        assert conf.shape == got.shape and conf[got].mean() > conf[~got].mean()
    assert tp / (tp + fp) > 0.85 and tp / (tp + fn) > 0.5, (tp, fp, fn)
    assert (out / "labels" / "geometry.npz").is_file()
