"""Tracking logic: the key-frame plan, fit-quality measures and outlier frames, runs of bad frames and
their re-fit from both sides."""

from types import SimpleNamespace

import numpy as np
import pytest

from toolkit.body.lbs import pose_body
from toolkit.body.model import load_model
from toolkit.fit.quality import frame_quality, neighbour_median, outliers
from toolkit.tracking import bad_runs, plan, refit_run

SETTINGS = {"quality_points": 5000, "skin_far_m": 0.01, "cloth_far_m": 0.08, "window": 3, "ratio": 2.0, "floor": 0.02}


def test_plan_keys_bridges_and_chunks():
    seq = list(range(1, 41))
    p = plan(seq[::2], seq, chunk=5, bridge_step=3)
    assert p.chunks == [seq[0:10:2], seq[10:20:2], seq[20:30:2], seq[30:40:2]]
    assert p.keys == [1, 11, 21, 31]
    assert p.bridges == [[], [2, 5, 8], [12, 15, 18], [22, 25, 28]]
    steps = [np.diff([k0, *b, k1]) for k0, b, k1 in zip(p.keys, p.bridges[1:], p.keys[1:])]
    assert all(s.max() <= 3 for s in steps)
    assert plan(seq[::2], seq, chunk=5, bridge_step=0).bridges == [[], [], [], []]
    assert plan(seq, seq, chunk=40, bridge_step=3).keys == [1]


def test_bad_runs():
    assert bad_runs(np.array([0, 1, 1, 0, 0, 1, 0, 1], dtype=bool)) == [(1, 2), (5, 5), (7, 7)]
    assert bad_runs(np.zeros(4, dtype=bool)) == []
    assert bad_runs(np.ones(3, dtype=bool)) == [(0, 2)]


def test_neighbour_median_excludes_the_frame_itself():
    v = np.array([1.0, 1.0, 9.0, 1.0, 1.0, np.nan, 3.0])
    m = neighbour_median(v, 1)
    assert np.allclose(m, [1.0, 5.0, 1.0, 5.0, 1.0, 2.0, np.nan], equal_nan=True)


def test_outliers_flag_a_frame_and_a_run_but_not_a_smooth_rise():
    scores = np.full(30, 0.05)
    scores[7] = 0.3
    scores[15:20] = 0.4
    flags = outliers(scores, SETTINGS)
    assert np.flatnonzero(flags).tolist() == [7, 15, 16, 17, 18, 19]
    smooth = np.linspace(0.04, 0.07, 30)
    assert not outliers(smooth, SETTINGS).any()
    low = np.full(10, 0.001)
    low[3] = 0.01
    assert not outliers(low, SETTINGS).any()  # below the absolute floor
    assert not outliers(np.full(5, np.nan), SETTINGS).any()


def test_quality_sees_a_misplaced_arm():
    model = load_model("test")
    pose = np.zeros((model.n_joints, 3))
    body = pose_body(model, pose, np.zeros(3)).vertices
    rng = np.random.default_rng(0)
    scan = body[rng.choice(len(body), 4000)] + rng.normal(scale=1e-3, size=(4000, 3))
    skin = np.ones(len(scan), dtype=bool)
    good = frame_quality(scan, skin, body, model.f, 1.0, SETTINGS)
    pose[model.joint_names.index("left_shoulder")] = [0.0, 0.0, 1.2]
    wrong = pose_body(model, pose, np.zeros(3)).vertices
    bad = frame_quality(scan, skin, wrong, model.f, 2.0, SETTINGS)
    assert good["unexplained"] < 0.01 and good["uncovered"] < 0.05
    assert bad["unexplained"] > 0.03 and bad["uncovered"] > 0.03 and bad["score"] > 4 * good["score"]
    cloth = frame_quality(scan, ~skin, wrong, model.f, 2.0, SETTINGS)
    assert cloth["unexplained"] < bad["unexplained"]  # cloth may stand off the body by cloth_far_m


def _fit(tag, energy):
    return SimpleNamespace(tag=tag, quality={"energy": energy})


def test_refit_run_keeps_the_lowest_energy_from_both_sides():
    calls = []
    energy = {("f", 3): 1.0, ("f", 4): 5.0, ("b", 4): 2.0, ("b", 3): 4.0}

    def fit_from(frame, init):
        side = "f" if init.tag in ("before", "f3") else "b"
        calls.append((frame, init.tag))
        return _fit(f"{side}{frame}", energy[(side, frame)])

    kept, how = refit_run([3, 4], [_fit("old3", 3.0), _fit("old4", 3.0)], _fit("before", 0), _fit("after", 0),
                          fit_from)
    assert [k.tag for k in kept] == ["f3", "b4"] and how == ["forward", "backward"]
    assert calls == [(3, "before"), (4, "f3"), (4, "after"), (3, "b4")]


def test_refit_run_keeps_the_old_fit_when_nothing_is_better():
    calls = []

    def fit_from(frame, init):
        calls.append(init.tag)
        return _fit("new", 2.0)

    kept, how = refit_run([0], [_fit("old", 1.0)], None, _fit("after", 0), fit_from)
    assert how == ["kept"] and kept[0].tag == "old" and calls == ["after"]  # no side before the sequence start


@pytest.mark.parametrize("step", [1, 2, 5])
def test_plan_bridges_never_span_more_than_the_step(step):
    seq = list(range(100, 160))
    p = plan(seq, seq, chunk=10, bridge_step=step)
    for k0, b, k1 in zip(p.keys, p.bridges[1:], p.keys[1:]):
        assert np.diff([k0, *b, k1]).max() <= step
