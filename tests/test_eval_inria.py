"""eval.inria: correspondence frames, landmark errors with known answers, cumulative curves, the layout reader."""


import numpy as np
import pytest

from eval.inria import (LandmarkErrors, correspondence_frames, cumulative_curve, evaluate_inria, landmark_errors,
                        marker_region, marker_table)
from eval.layout import discover_methods
from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.results import frame_name
from toolkit.scan import write_ply

def test_correspondence_frames_spread_over_usable_frames():
    usable = np.ones(30, bool)
    usable[:4] = False
    idx = correspondence_frames(usable, 10)
    assert len(idx) == 10 and idx[0] == 4 and idx[-1] == 29 and np.all(np.diff(idx) > 0)
    assert list(correspondence_frames(usable[:7], 10)) == [4, 5, 6]


def test_markers_off_the_surface_give_their_offset(toy_model, posed_sequence):
    model = toy_model()
    bodies, markers = posed_sequence(model, 12)
    err, sets = landmark_errors(bodies, markers, n_sets=10)
    assert len(sets) == 10
    np.testing.assert_allclose(err, 0.01, atol=1e-9)


def test_unseen_markers_and_missing_bodies_are_nan(toy_model, posed_sequence):
    model = toy_model()
    bodies, markers = posed_sequence(model, 8)
    markers[2, 1] = np.nan
    bodies[5] = np.nan
    err, sets = landmark_errors(bodies, markers, n_sets=4)
    assert 5 not in sets
    assert np.isnan(err[2, 1]) and np.isnan(err[5]).all()
    assert np.isfinite(err[2, 0]) and np.isfinite(err[[0, 1, 3, 4, 6, 7]]).all()


def test_averaging_over_sets_reduces_one_bad_correspondence(toy_model, posed_sequence):
    """A marker that sits over a different vertex in one frame only is mismatched in one of the sets."""
    model = toy_model()
    bodies, markers = posed_sequence(model, 10)
    markers[0, 0] = bodies[0, 400]
    err, _ = landmark_errors(bodies, markers, n_sets=10)
    one_set, _ = landmark_errors(bodies, markers, n_sets=1)
    bad = np.arange(1, 10)
    assert np.all(err[bad, 0] < one_set[bad, 0])
    np.testing.assert_allclose(err[bad, 1:], 0.01, atol=1e-9)


def test_cumulative_curve_known_shares():
    d, share = cumulative_curve(np.array([1.0, 2.0, 3.0, 4.0, np.nan]), d_max=4.0, n=9)
    np.testing.assert_allclose(d, np.linspace(0, 4, 9))
    assert share[0] == 0.0 and share[5] == 0.5 and share[-1] == 1.0
    assert np.all(np.diff(share) >= 0)


def test_evaluate_inria_layout(tmp_path, write_inria):
    root, out, _ = write_inria(tmp_path)
    res = {r.method: r for r in evaluate_inria(Dataset(root), discover_methods(out), n_sets=10, progress=False)}
    assert set(res) == {"naive", "detailed"}
    assert res["detailed"].mean() == pytest.approx(10.0, abs=1e-4)
    assert res["detailed"].frames[0] == 10 and len(res["detailed"].correspondence_frames) == 10
    np.testing.assert_allclose(res["detailed"].frame_mean(), 10.0, atol=1e-4)
    assert res["naive"].as_dict()["marker_names"][0] == "m0"


def test_topology_change_is_a_clear_error(tmp_path, write_inria):
    root, out, model = write_inria(tmp_path)
    seq = "layered_knee"
    V = model.v_template[:-3]
    F = model.f[np.all(model.f < len(V), axis=1)]
    write_ply(out / "s1" / seq / "detailed" / frame_name(seq, 12), V * 1000, F)
    with pytest.raises(UnderclothError, match="one topology"):
        evaluate_inria(Dataset(root), discover_methods(out), progress=False)


def test_marker_table_groups_markers_by_region():
    assert [marker_region(n) for n in ("head_top", "left_wrist", "right_elbow", "sacrum", "left_knee_lateral",
                                       "right_heel", "tail")] == ["head", "hands", "arms", "torso", "legs", "feet",
                                                                  "other"]
    errors = np.array([[1.0, 2.0, 30.0], [3.0, np.nan, 50.0]])
    marks = [LandmarkErrors("s", "q", m, [1, 2], ["head_top", "neck_back", "left_toe"], errors * k, [1])
             for m, k in (("registration", 2.0), ("detailed", 1.0))]
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]] for r in marker_table(marks).splitlines()}
    assert rows["region / marker"] == ["registration", "detailed"]
    assert rows["**head**"] == ["**4.0**", "**2.0**"]  # mean of 1, 2, 3 (the NaN left out), x2 for registration
    assert rows["neck back"] == ["4.0", "2.0"] and rows["**feet**"] == ["**80.0**", "**40.0**"]
    assert "**torso**" not in rows


def test_registration_is_a_method_only_when_asked(tmp_path, write_inria):
    root, out, model = write_inria(tmp_path)
    seq = "layered_knee"
    write_ply(out / "s1" / seq / "registration" / frame_name(seq, 10), model.v_template * 1000, model.f)
    assert "registration" not in {m.name for m in discover_methods(out)}
    names = [m.name for m in discover_methods(out, with_registration=True)]
    assert names == ["naive", "registration", "detailed"]
