"""Known-answer tests of eval.metrics: offsets along normals, identical meshes, statistics, unposed comparison."""

import numpy as np
import pytest

from eval.metrics import (ErrorStats, SurfaceError, error_stats, surface_error,
                          unposed_surface_error, weighted_quantile, body_transforms)
from toolkit.body.lbs import pose_body
from toolkit.body.model import BodyModel
from toolkit.geometry import vertex_normals


def sphere(radius=0.1, resolution=30):
    """An icosphere-like triangle mesh (N, 3), (M, 3) in metres."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=resolution)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def toy_model(n_around=24, n_along=41):
    """A two-joint tube model (Y up, 1 m long, bends at y = 0), without shape or pose correctives."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=0.08, height=1.0, resolution=n_around, split=n_along - 1)
    V = np.asarray(m.vertices, dtype=np.float64)[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    F = np.asarray(m.triangles, dtype=np.int64)[:, [0, 2, 1]]
    w1 = 1.0 / (1.0 + np.exp(-V[:, 1] / 0.05))
    J = np.zeros((2, len(V)))
    bottom, mid = np.isclose(V[:, 1], -0.5), np.abs(V[:, 1]) < 1e-6
    J[0, bottom] = 1.0 / bottom.sum()
    J[1, mid] = 1.0 / mid.sum()
    return BodyModel(v_template=V, f=F, shapedirs=np.zeros((len(V), 3, 1)), J_regressor=J,
                     weights=np.column_stack([1 - w1, w1]), parents=np.array([-1, 0]), joint_names=("root", "mid"))


def test_offset_along_normals_gives_offset():
    V, F = sphere()
    e = surface_error(V, F, V + 0.002 * vertex_normals(V, F), F)
    for s in (e.forward, e.reverse, e.symmetric):
        assert s.mean == pytest.approx(2.0, abs=0.01)
        assert s.median == pytest.approx(2.0, abs=0.01)
        assert s.p95 == pytest.approx(2.0, abs=0.01)
    assert e.forward.n == len(V)


def test_tube_offset_along_normals_gives_offset():
    """On a prism of n sides a 2 mm offset along vertex normals lies 2 cos(pi / n) to 2 mm from the other
    surface; the cap rims' normals point diagonally, so the reverse mean dips below that."""
    model = toy_model(n_around=24)
    V, F = model.v_template, model.f
    e = surface_error(V, F, V + 0.002 * vertex_normals(V, F), F)
    low = 2.0 * np.cos(np.pi / 24) - 1e-6
    assert low <= e.forward.median <= 2.0 + 1e-6
    assert low <= e.reverse.median <= 2.0 + 1e-6
    assert e.forward.mean == pytest.approx(2.0, abs=0.05)
    assert e.reverse.mean < 2.0


def test_body_offset_along_normals_gives_2mm():
    """A shipped body posed, pushed out 2 mm along its vertex normals: every vertex's copy is exactly 2 mm away,
    so no distance exceeds 2 mm, and faceting and creases pull the mean only slightly below it."""
    from toolkit.body import load_model

    model = load_model("female")
    pose = np.zeros((24, 3))
    pose[16, 2], pose[17, 2], pose[1, 0] = -0.8, 0.8, -0.4
    V = pose_body(model, pose, np.array([0.1, 0.9, 0.0])).vertices
    e = surface_error(V, model.f, V + 0.002 * vertex_normals(V, model.f), model.f)
    for s in (e.forward, e.reverse, e.symmetric):
        assert s.mean == pytest.approx(2.0, abs=0.1)
        assert s.median == pytest.approx(2.0, abs=0.03)
        assert s.max <= 2.0 + 1e-6
    mm = surface_error(V * 1000, model.f, (V + 0.002 * vertex_normals(V, model.f)) * 1000, model.f)
    assert mm.forward.mean / 1000 == pytest.approx(e.forward.mean, rel=1e-4)


def test_identical_meshes_give_zero():
    V, F = sphere()
    e = surface_error(V, F, V.copy(), F.copy())
    assert e.forward.max == pytest.approx(0.0, abs=1e-6)
    assert e.reverse.max == pytest.approx(0.0, abs=1e-6)
    assert e.symmetric.rms == pytest.approx(0.0, abs=1e-6)


def test_error_is_in_mm_and_independent_of_direction_when_one_side_shrinks():
    V, F = sphere(0.1)
    e = surface_error(V, F, 0.9 * V, F)
    assert e.forward.mean == pytest.approx(10.0, abs=0.1)
    assert e.reverse.mean == pytest.approx(10.0, abs=0.1)


def test_error_stats_known_values():
    d = np.array([1.0, 2.0, 3.0, 4.0]) / 1000
    s = error_stats(d)
    assert isinstance(s, ErrorStats)
    assert s.mean == pytest.approx(2.5)
    assert s.median == pytest.approx(2.5)
    assert s.rms == pytest.approx(np.sqrt(7.5))
    assert s.p95 == pytest.approx(np.quantile([1, 2, 3, 4], 0.95))
    assert s.max == pytest.approx(4.0) and s.n == 4
    assert np.isnan(error_stats(np.zeros(0)).mean)


def test_weighted_quantile_matches_numpy_for_equal_weights():
    x = np.random.default_rng(0).normal(size=101)
    for q in (0.0, 0.3, 0.5, 0.95, 1.0):
        assert weighted_quantile(x, np.ones_like(x), q) == pytest.approx(np.quantile(x, q))


def test_symmetric_weighs_directions_equally():
    e = SurfaceError(gt_to_est=np.full(10, 1e-3), est_to_gt=np.full(30, 3e-3))
    assert e.symmetric.mean == pytest.approx(2.0)
    assert e.symmetric.rms == pytest.approx(np.sqrt(5.0))
    assert e.symmetric.n == 40
    assert set(e.summary()) == {"forward", "reverse", "symmetric"}


def test_unposed_error_removes_pose_error():
    model = toy_model()
    gt = pose_body(model, np.array([[0, 0, 0], [0.8, 0, 0]]))
    est = pose_body(model, np.array([[0, 0, 0], [0.5, 0, 0]]))
    posed = surface_error(gt.vertices, model.f, est.vertices, model.f)
    unposed = unposed_surface_error(gt.vertices, model.f, est.vertices, model.f, est.vertex_transforms,
                                    gt.vertex_transforms)
    assert posed.forward.mean > 20.0
    assert unposed.forward.max == pytest.approx(0.0, abs=1e-3)
    assert unposed.reverse.max == pytest.approx(0.0, abs=1e-3)


def test_unposed_error_keeps_shape_error():
    model = toy_model()
    pose = np.array([[0.1, 0.2, 0], [0.7, 0, 0]])
    V0, F = model.v_template, model.f
    est = pose_body(model, pose, template=V0 + 0.002 * vertex_normals(V0, F))
    gt_T = body_transforms(model, pose, np.zeros(3))
    gt_V = pose_body(model, pose).vertices
    e = unposed_surface_error(gt_V, F, est.vertices, F, est.vertex_transforms, gt_T)
    assert e.forward.mean == pytest.approx(2.0, abs=0.05)
    at_rest = unposed_surface_error(V0, F, est.vertices, F, est.vertex_transforms)
    assert at_rest.forward.mean == pytest.approx(e.forward.mean, abs=1e-9)
