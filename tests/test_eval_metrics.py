"""Known-answer tests of eval.metrics: offsets along normals, identical meshes, statistics, unposed comparison."""

import numpy as np
import pytest

from eval.metrics import (ErrorStats, SurfaceError, error_stats, surface_error,
                          unposed_surface_error, weighted_quantile, body_transforms)
from toolkit.body.lbs import pose_body
from toolkit.geometry import vertex_normals


def test_offset_along_normals_gives_offset(sphere):
    V, F = sphere()
    e = surface_error(V, F, V + 0.002 * vertex_normals(V, F), F)
    for s in (e.forward, e.reverse, e.symmetric):
        assert s.mean == pytest.approx(2.0, abs=0.01)
        assert s.median == pytest.approx(2.0, abs=0.01)
        assert s.p95 == pytest.approx(2.0, abs=0.01)
    assert e.forward.n == len(V)


def test_tube_offset_along_normals_gives_offset(toy_model):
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


def test_identical_meshes_give_zero(sphere):
    V, F = sphere()
    e = surface_error(V, F, V.copy(), F.copy())
    assert e.forward.max == pytest.approx(0.0, abs=1e-6)
    assert e.reverse.max == pytest.approx(0.0, abs=1e-6)
    assert e.symmetric.rms == pytest.approx(0.0, abs=1e-6)


def test_error_is_in_mm_and_independent_of_direction_when_one_side_shrinks(sphere):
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


def test_unposed_error_removes_pose_error(toy_model):
    model = toy_model()
    gt = pose_body(model, np.array([[0, 0, 0], [0.8, 0, 0]]))
    est = pose_body(model, np.array([[0, 0, 0], [0.5, 0, 0]]))
    posed = surface_error(gt.vertices, model.f, est.vertices, model.f)
    unposed = unposed_surface_error(gt.vertices, model.f, est.vertices, model.f, est.vertex_transforms,
                                    gt.vertex_transforms)
    assert posed.forward.mean > 20.0
    assert unposed.forward.max == pytest.approx(0.0, abs=1e-3)
    assert unposed.reverse.max == pytest.approx(0.0, abs=1e-3)


def test_unposed_error_keeps_shape_error(toy_model):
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


def test_part_means_by_model_parts_and_by_nearest_vertex():
    from eval.metrics import REPORT_PARTS, model_part_labels, part_labels_by_nearest, part_means
    from toolkit.body import load_model

    model = load_model("test")
    labels = model_part_labels(model)
    assert labels.min() == 0 and set(np.unique(labels)) == set(range(len(REPORT_PARTS)))
    dist = (labels + 1) * 0.001
    means = part_means(dist, labels)
    assert list(means) == list(REPORT_PARTS)
    assert means["head"] == pytest.approx(1.0) and means["torso"] == pytest.approx(6.0)
    shifted = model.v_template + 0.001
    np.testing.assert_array_equal(part_labels_by_nearest(shifted, model.v_template, labels), labels)
    assert np.isnan(part_means(dist, np.zeros_like(labels))["feet"])
