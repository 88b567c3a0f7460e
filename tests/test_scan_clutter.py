"""Scanner input: far outliers, floors and turntables, huge point counts, point clouds fitted as meshes."""

import logging

import numpy as np
import pytest
from eval.bench.bm_scanner import disc_points, turntable_points
from toolkit.scan import Scan, clean_scan, cleaning_settings, read_clean_scan, read_scan, write_ply
from toolkit.scan.planes import remove_support_planes

UP = np.array([0.0, 1.0, 0.0])


def _tilt(points, pivot, degrees=7.0):
    """points (P, 3) rotated about the z axis through pivot (3,) and moved off the origin."""
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return (points - pivot) @ R.T + pivot + [0.3, -0.25, 0.4]


def _squatting_cloud(person_cloud):
    """The ellipsoid person with an arm lowered so that the hand (its lower end) is 1.5 cm above the
    feet's floor; points (P, 3) and the floor height."""
    P, _ = person_cloud(30000, seed=1)
    arm = P[:, 0] > 0.2
    P[arm, 1] -= P[arm, 1].min() - (P[:, 1].min() + 0.015)
    return P, P[:, 1].min() - 0.002


def test_floor_and_turntable_removed_not_feet_or_hand(person_cloud):
    rng = np.random.default_rng(0)
    P, floor_y = _squatting_cloud(person_cloud)
    foot = np.array([0.0, floor_y, 0.0])
    clutter = np.vstack([turntable_points(foot, 0.4, 0.07, 6000, rng, 0.001),
                         disc_points(foot - 0.07 * UP, UP, 1.2, 12000, rng, 0.001)])
    scene = _tilt(np.vstack([P, clutter]), foot)
    keep, planes = remove_support_planes(scene, cleaning_settings())
    assert planes == 2
    assert keep[:len(P)].mean() > 0.995
    assert keep[:len(P)][P[:, 1] > floor_y + 0.012].all()  # the hand 1.5 cm above the floor included
    assert keep[:len(P)][P[:, 1] < floor_y + 0.03].mean() > 0.8  # only the soles' bottoms go
    assert keep[len(P):].mean() < 0.02


def test_flat_back_of_a_bent_person_is_no_support(person_cloud):
    """A flat back facing up (a person bent forward) holds more points than the floor under the feet:
    the floor goes, the back stays (a support has the person above it)."""
    rng = np.random.default_rng(0)
    P, _ = person_cloud(30000)
    back = disc_points(np.array([0.0, 1.55, 0.0]), UP, 0.25, 6000, rng, 0.001)
    floor = disc_points(np.array([0.0, P[:, 1].min() - 0.002, 0.0]), UP, 0.6, 3000, rng, 0.001)
    keep, planes = remove_support_planes(_tilt(np.vstack([P, back, floor]), np.zeros(3)), cleaning_settings())
    assert planes == 1
    assert keep[len(P):len(P) + len(back)].all() and keep[len(P) + len(back):].mean() < 0.02


def test_body_without_floor_keeps_every_point(person_cloud):
    P, _ = person_cloud(30000)
    for pts in (P, _tilt(P, P.mean(0), 40.0)):
        keep, planes = remove_support_planes(pts, cleaning_settings())
        assert planes == 0 and keep.all()


def test_far_outliers_dropped_first_with_a_warning(tmp_path, caplog, person_cloud):
    P, _ = person_cloud(20000)
    pts = np.vstack([P * 1000, [[1e20, 0, 0]], np.full((10, 3), 1e15), [[np.nan, 0, 0]], [[np.inf, 1, 1]]])
    write_ply(tmp_path / "far.ply", pts)
    with caplog.at_level(logging.WARNING, logger="toolkit.scan.clean"):
        scan, counts = read_clean_scan(tmp_path / "far.ply")
    assert scan.units == "mm"
    assert counts["far_outliers"] == 11 and counts["nonfinite_points"] == 2
    assert "11 far outliers" in caplog.text and "2 non-finite points" in caplog.text
    assert scan.cleaning == counts and (scan.source_index < len(P)).all()
    write_ply(tmp_path / "clean.ply", P * 1000)
    ref, _ = read_clean_scan(tmp_path / "clean.ply")
    assert np.array_equal(ref.points, scan.points) and np.array_equal(ref.normals, scan.normals)


def test_units_not_fooled_by_many_far_points(tmp_path, person_cloud):
    P, _ = person_cloud(20000)
    far = np.random.default_rng(0).uniform(-1e6, 1e6, size=(len(P) // 20, 3))
    write_ply(tmp_path / "m.ply", np.vstack([P, far]))
    assert read_scan(tmp_path / "m.ply").units == "m"


def test_huge_point_count_is_sampled(person_cloud):
    P, N = person_cloud(240000)
    settings = dict(cleaning_settings(), max_points=50000)
    scan = Scan(points=P, faces=None, normals=np.zeros_like(P))
    out, counts = clean_scan(scan, settings)
    assert out.n_points <= 50000 and counts["sampled_out"] == len(P) - 50000
    agree = np.einsum("ij,ij->i", out.normals, N[out.source_index])
    assert np.median(agree) > 0.99 and (agree > 0).mean() > 0.97


@pytest.fixture(scope="module")
def model():
    from toolkit.body.model import MODELS_DIR, load_model

    if not (MODELS_DIR / "test.npz").exists():
        pytest.skip("shipped test model not built")
    return load_model("test")


def _fit_error(path, frame, model):
    from eval.bench.bm_fit import point_distances
    from toolkit.fit.stages import register_frame
    from toolkit.specs import load_spec

    spec = load_spec("buff")
    scan, counts = read_clean_scan(path)
    fit = register_frame(scan, model, spec["weights"], spec["solver"])
    return point_distances(frame.body, fit.vertices, model.f).mean(), fit, counts


def test_point_cloud_with_floor_and_outliers_fitted_like_the_clean_cloud(model, tmp_path):
    from eval.bench.bm_fit import synthetic_frame

    rng = np.random.default_rng(2)
    frame = synthetic_frame(model, rng, 8000, yaw=0.7, holes=0.03, noise_m=0.001)
    P = frame.scan.points
    foot = np.array([np.median(P[:, 0]), frame.body[:, 1].min() - 0.002, np.median(P[:, 2])])
    floor = disc_points(foot, UP, 1.0, 2500, rng, 0.001)
    stray = rng.uniform(P.min(0) - 0.5, P.max(0) + 0.5, size=(60, 3))
    write_ply(tmp_path / "clean.ply", P)
    write_ply(tmp_path / "cluttered.ply", np.vstack([P, floor, stray, [[1e20, 0, 0]], np.full((10, 3), -1e15)]))
    err_clean, _, _ = _fit_error(tmp_path / "clean.ply", frame, model)
    err, _, counts = _fit_error(tmp_path / "cluttered.ply", frame, model)
    assert counts["far_outliers"] == 11 and counts["support_planes"] == 1
    assert counts["support_plane_points"] + counts["debris_points"] >= 2500
    assert err_clean < 3e-3 and err < err_clean + 0.5e-3


def test_one_vertex_at_1e20_does_not_change_a_mesh_fit(model, tmp_path):
    """A vertex at 1e20 gives the fit of the mesh without that vertex (bit for bit), as good as the whole mesh's
    (both under 2 mm; a cold start on one vertex less may end in another sub-millimetre minimum)."""
    from eval.bench.bm_fit import synthetic_frame
    from toolkit.body.lbs import pose_body

    frame = synthetic_frame(model, np.random.default_rng(3), 100, yaw=-0.4)
    V = pose_body(model, frame.pose, frame.trans, frame.beta).vertices
    fits = {}
    for name, value in (("whole", None), ("far", 1e20), ("missing", np.nan)):
        W = V.copy()
        if value is not None:
            W[123] = value
        write_ply(tmp_path / f"{name}.ply", W, model.f)
        fits[name] = _fit_error(tmp_path / f"{name}.ply", frame, model)
    assert fits["far"][2]["far_outliers"] == 1 and fits["missing"][2]["nonfinite_points"] == 1
    assert np.array_equal(fits["far"][1].vertices, fits["missing"][1].vertices)
    assert fits["whole"][0] < 2e-3 and fits["far"][0] < 2e-3
