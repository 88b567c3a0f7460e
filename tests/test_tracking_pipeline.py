"""Tracking in `undercloth fit`: chunk key frames registered first (no cold start inside a sequence),
a deliberately bad frame found and re-fitted from its neighbours, the same results for 1 and 2 workers."""

import json

import numpy as np
import pytest

from eval.metrics import surface_error
from toolkit.body.lbs import pose_body
from toolkit.body.model import load_model
from toolkit.datasets import Dataset
from toolkit.fit.frame import FrameFit
from toolkit.pipeline import FitOptions, fit_path
from toolkit.synth.generate import SynthConfig, generate

pytestmark = pytest.mark.slow

SEQ = "shortlong_shoulders_mill"
FRAMES = 12
CHUNK = 4  # keys 1, 5, 9; the chunk boundaries fall inside the arms' circling


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    generate(SynthConfig(out=root, garments=["shortlong"], actions=["shoulders_mill"], frames=FRAMES,
                         resolution=4000, seed=1, models={"female": "test", "male": "test"}), progress=False)
    return root


def _fit(dataset, out, workers):
    run, = fit_path(dataset, out, FitOptions(model="test", chunk=CHUNK, workers=workers))
    return run


@pytest.fixture(scope="module")
def fitted(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("two_workers")
    return out, _fit(dataset, out, workers=2)


def _registration(out, frame):
    return out / "00001" / SEQ / "registration" / f"{SEQ}.{frame:06d}.npz"


def _errors(dataset, out, frames):
    seq = Dataset(dataset).sequence("00001", SEQ)
    errors = []
    for f in frames:
        fit = FrameFit.load(_registration(out, f))
        errors.append(surface_error(*seq.gt_body(f), fit.vertices, fit.faces).forward.mean)
    return np.array(errors)


def test_chunk_keys_are_tracked_not_cold_started(dataset, fitted):
    out, run = fitted
    tracking = run["tracking"]
    assert tracking["keys"] == [1, 5, 9] and tracking["cold_starts"] == [1]
    assert sorted(map(int, tracking["per_frame"])) == list(range(1, FRAMES + 1))
    assert all(q["score"] >= 0 for q in tracking["per_frame"].values())
    err = _errors(dataset, out, range(1, FRAMES + 1))
    for key in (5, 9):  # no jump at a chunk boundary
        assert err[key - 1] < 1.5 * err[key - 2] + 2.0, err
    stored = json.loads((out / "00001" / SEQ / "run.json").read_text())
    assert stored["tracking"]["keys"] == [1, 5, 9] and stored["tracking"]["bad_frames"] == run["tracking"]["bad_frames"]


def test_bad_frame_is_found_and_refitted(dataset, tmp_path, monkeypatch):
    """Frame 7 comes out of its first fit with both arms 80 degrees off (and frame 8 starts from it): the
    quality check flags it, the re-fit from its neighbours replaces it and it is not named bad."""
    import toolkit.tasks as tasks

    model, original, bad_frame = load_model("test"), tasks.register_scan, 7
    spoiled = []

    def spoil(seq, frame, scan, model_, spec, prev, joints, coarse=False):
        reg = original(seq, frame, scan, model_, spec, prev, joints, coarse)
        if frame != bad_frame or spoiled:
            return reg
        spoiled.append(frame)
        fit, pose = reg.fit, reg.fit.pose.copy()
        for side in ("left_shoulder", "right_shoulder"):
            pose[model.joint_names.index(side)] += [0.0, 0.0, 1.4]
        fit.pose, fit.vertices = pose, pose_body(model, pose, fit.trans, fit.beta, fit.T_Est).vertices
        fit.energies = dict(fit.energies, total=10 * fit.energies["total"])
        reg.quality = tasks.frame_quality_of(spec, scan, fit)
        return reg

    monkeypatch.setattr(tasks, "register_scan", spoil)
    tracking = _fit(dataset, tmp_path, workers=1)["tracking"]
    assert spoiled == [bad_frame]
    assert tracking["refitted"].get(str(bad_frame)) in ("forward", "backward"), tracking["refitted"]
    assert bad_frame not in tracking["bad_frames"] and bad_frame not in tracking["cold_starts"]
    err = _errors(dataset, tmp_path, [bad_frame - 1, bad_frame, bad_frame + 1])
    assert err[1] < 1.5 * max(err[0], err[2]) + 2.0, err


def test_one_worker_gives_the_same_registration(dataset, fitted, tmp_path):
    two, run2 = fitted
    run1 = _fit(dataset, tmp_path, workers=1)
    for f in range(1, FRAMES + 1):
        with np.load(_registration(two, f)) as a, np.load(_registration(tmp_path, f)) as b:
            for key in ("pose", "trans", "beta", "vertices"):
                assert np.array_equal(a[key], b[key]), (f, key)
    assert run1["tracking"]["per_frame"] == run2["tracking"]["per_frame"]
    assert run1["tracking"]["bad_frames"] == run2["tracking"]["bad_frames"]
