"""Semantic prior and per-frame segmentation on a toy banded body."""

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from toolkit.geometry import mesh_edges
from toolkit.segment.appearance import FURTHER, LOWER, SKIN, UPPER, fit_appearance
from toolkit.segment.frame import CLOTH, segment_frame, vertex_unary
from toolkit.segment.prior import prior_from_groups
from toolkit.specs import load_spec

SPEC = load_spec("buff")["segmentation"]

BANDS = (("feet", 0.05, FURTHER), ("calves", 0.25, LOWER), ("thighs", 0.45, LOWER), ("torso", 0.75, UPPER),
         ("upper_arms", 0.8, UPPER), ("forearms", 0.85, SKIN), ("hands", 0.9, SKIN), ("head", 1.01, SKIN))
COLOURS = {SKIN: (0.85, 0.62, 0.5), UPPER: (0.15, 0.3, 0.75), LOWER: (0.25, 0.25, 0.27), FURTHER: (0.95, 0.95, 0.9)}


def _toy_body(n_theta=40, n_z=100):
    """A vertical cylinder of height 1 m whose height bands play the body groups."""
    t = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    z = np.linspace(0, 1, n_z)
    T, Z = np.meshgrid(t, z)
    V = np.stack([0.15 * np.cos(T).ravel(), Z.ravel(), 0.15 * np.sin(T).ravel()], 1)
    idx = np.arange(n_theta * n_z).reshape(n_z, n_theta)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    lows = np.array([0.0] + [hi for _, hi, _ in BANDS[:-1]])
    band = np.searchsorted(lows, V[:, 1], side="right") - 1
    groups = {name: band == i for i, (name, _, _) in enumerate(BANDS)}
    truth = np.array([cls for _, _, cls in BANDS])[band]
    return V, F, groups, truth


def _toy_scan(rng, V, truth, per_vertex=6, noise=0.03, corrupt=None):
    """Scan points around the template vertices, coloured by their vertex's true class."""
    src = np.repeat(np.arange(len(V)), per_vertex)
    pts = V[src] + rng.normal(0, 0.004, (len(src), 3))
    labels = truth[src]
    base = np.array([COLOURS[c] for c in labels])
    if corrupt is not None:
        bad = corrupt[src] & (rng.random(len(src)) < 0.6)
        base[bad] = COLOURS[UPPER]
    rgb = np.clip(base * (0.85 + 0.3 * rng.random((len(src), 1))) + rng.normal(0, noise, base.shape), 0, 1)
    return SimpleNamespace(points=pts, colors=rgb, path="toy.ply"), labels


def _waist(V):
    return (V[:, 1] >= 0.45) & (V[:, 1] < 0.5)


def test_prior_prefers_and_forbids():
    V, F, groups, truth = _toy_body(10, 60)
    cost = prior_from_groups(groups, _waist(V), prefer=2.0, forbid=1000.0)
    assert cost.shape == (len(V), 4)
    head = groups["head"]
    assert np.all(cost[head, SKIN] == 0) and np.all(cost[head, UPPER] >= 2.0)
    assert np.all(cost[head, LOWER] >= 1000.0)
    assert np.all(cost[groups["torso"], UPPER] == 0)
    assert np.all(cost[groups["torso"] & ~_waist(V), LOWER] == 1002.0)
    assert np.all(cost[groups["torso"] & _waist(V), LOWER] == 2.0)
    assert np.all(cost[groups["thighs"], LOWER] == 0) and np.all(cost[groups["thighs"], SKIN] == 2.0)
    assert np.all(cost[groups["calves"] | groups["feet"], UPPER] == 1000.0)
    assert np.all(cost[groups["calves"], [SKIN]] == 0)
    assert np.all(np.isfinite(cost))


def test_vertex_unary_sums_points_per_vertex():
    costs = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    u = vertex_unary(costs, np.array([2, 0, 2]), 4)
    np.testing.assert_array_equal(u, [[3, 4], [0, 0], [6, 8], [0, 0]])


@pytest.fixture(scope="module")
def toy():
    V, F, groups, truth = _toy_body()
    rng = np.random.default_rng(0)
    scan, _ = _toy_scan(rng, V, truth)
    app = fit_appearance(scan, V, groups, {**SPEC, "max_modes": 6, "fit_points": 8000})
    return V, F, groups, truth, app


def test_appearance_on_toy_body_finds_all_classes(toy):
    V, F, groups, truth, app = toy
    assert set(app.classes) == {SKIN, UPPER, LOWER, FURTHER}
    probe = np.array([COLOURS[c] for c in (SKIN, UPPER, LOWER, FURTHER)])
    assert list(app.predict_class(probe)) == [SKIN, UPPER, LOWER, FURTHER]


def test_segment_frame_accuracy_and_prior_fixes_corrupted_hands(toy):
    V, F, groups, truth, app = toy
    rng = np.random.default_rng(1)
    scan, gt = _toy_scan(rng, V, truth, corrupt=groups["hands"] | groups["head"])
    prior = prior_from_groups(groups, _waist(V), prefer=8.0, forbid=1000.0)
    with_prior = segment_frame(scan, V, F, app, prior, {**SPEC, "pairwise": 1.0, "refine_k": 1})
    without = segment_frame(scan, V, F, app, None, {**SPEC, "pairwise": 1.0, "refine_k": 1})
    assert with_prior.vertex_labels.shape == (len(V),) and with_prior.point_labels.shape == (len(gt),)
    acc = np.mean(with_prior.point_labels == gt)
    acc_np = np.mean(without.point_labels == gt)
    bare = groups["hands"] | groups["head"]
    assert acc > 0.97
    assert np.mean(with_prior.vertex_labels[bare] == SKIN) > np.mean(without.vertex_labels[bare] == SKIN) + 0.2
    assert acc > acc_np


def test_smoothness_removes_isolated_noise(toy):
    V, F, groups, truth, app = toy
    rng = np.random.default_rng(2)
    scan, gt = _toy_scan(rng, V, truth, per_vertex=2, noise=0.12)
    raw = app.predict_class(scan.colors)
    seg = segment_frame(scan, V, F, app, None, {**SPEC, "pairwise": 2.0, "refine_k": 1}, edges=mesh_edges(F))
    assert np.mean(seg.point_labels == gt) > np.mean(raw == gt)


def test_no_colour_or_ablation_is_all_cloth(toy, caplog):
    V, F, groups, truth, app = toy
    scan, _ = _toy_scan(np.random.default_rng(3), V, truth, per_vertex=1)
    grey = SimpleNamespace(points=scan.points, colors=None, path="grey.ply")
    with caplog.at_level(logging.WARNING):
        seg = segment_frame(grey, V, F, app, None, SPEC)
    assert "grey.ply" in caplog.text
    assert np.all(seg.point_labels == CLOTH) and np.all(seg.vertex_labels == CLOTH)
    seg = segment_frame(scan, V, F, app, None, SPEC, all_cloth=True)
    assert np.all(seg.point_labels == CLOTH) and seg.point_labels.shape == (len(scan.points),)
