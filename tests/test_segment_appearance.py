"""Appearance model: hue-safe encoding, BIC rule, mode classes, costs, save/load."""

import colorsys

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.segment.appearance import (FURTHER, LOWER, SKIN, UPPER, Appearance, choose_k, classify_modes,
                                        fit_mixture, hsv_features, load_appearance)


def test_hsv_features_match_colorsys_and_wrap_hue():
    rng = np.random.default_rng(0)
    rgb = rng.random((200, 3))
    rgb[:5] = [[0.5, 0.5, 0.5], [0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 0, 1]]
    f = hsv_features(rgb)
    ref = np.array([colorsys.rgb_to_hsv(*c) for c in rgb])
    expect = np.stack([ref[:, 1] * np.cos(2 * np.pi * ref[:, 0]), ref[:, 1] * np.sin(2 * np.pi * ref[:, 0]),
                       ref[:, 2]], 1)
    np.testing.assert_allclose(f, expect, atol=1e-12)
    reds = hsv_features(np.array([[1.0, 0.0, 0.02], [1.0, 0.02, 0.0]]))
    assert np.linalg.norm(reds[0] - reds[1]) < 0.05
    greys = hsv_features(np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5001]]))
    assert np.linalg.norm(greys[0] - greys[1]) < 1e-3


def test_choose_k_takes_the_elbow_not_the_raw_minimum():
    bic = np.array([1000.0, 400.0, 100.0, 95.0, 93.0, 92.0, 91.0])
    assert choose_k(bic, 0.02) == 3
    assert choose_k(bic, 0.0) == 7
    assert choose_k(np.array([5.0, 6.0, 7.0]), 0.02) == 1


def _colour_clusters(rng, n_per, centres, spread=0.03):
    rgb = np.concatenate([np.clip(c + rng.normal(0, spread, (n_per, 3)), 0, 1) for c in centres])
    return rgb, np.repeat(np.arange(len(centres)), n_per)


def test_fit_mixture_finds_well_separated_colours():
    rng = np.random.default_rng(1)
    centres = np.array([[0.85, 0.62, 0.5], [0.15, 0.3, 0.75], [0.25, 0.25, 0.27], [0.9, 0.9, 0.2]])
    rgb, truth = _colour_clusters(rng, 1500, centres)
    gm, bic = fit_mixture(hsv_features(rgb), 6, 0.02, 0)
    assert gm.n_components == 4
    assert bic.shape == (6,)
    pred = gm.predict(hsv_features(rgb))
    purity = sum(np.bincount(truth[pred == m]).max() for m in np.unique(pred)) / truth.size
    assert purity > 0.99


def _random_groups(rng, n):
    """Group names and masks {name: (n,) bool} of n points spread over the body groups."""
    names = ("head", "hands", "feet", "torso", "upper_arms", "forearms", "thighs", "calves")
    where = rng.choice(len(names), n, p=[0.1, 0.05, 0.05, 0.3, 0.1, 0.1, 0.2, 0.1])
    return names, {k: where == i for i, k in enumerate(names)}


SPEC = {"skin_lift": 0.5, "garment_share": 0.2, "shared_share": 0.15, "skin_like_distance": 1.5}


def _mode_colours(rng, mode: np.ndarray) -> np.ndarray:
    """Colour features (P, 3) around one mean per mode id in `mode` (P,)."""
    means = hsv_features(np.array([[0.85, 0.62, 0.5], [0.15, 0.3, 0.75], [0.25, 0.25, 0.27], [0.9, 0.9, 0.2]]))
    return means[mode] + rng.normal(0, 0.02, (mode.size, 3))


def test_naked_scan_is_skin_only_and_a_bare_torso_stays_skin():
    """Shading splits skin into modes that all appear on head and hands: no garment class. A small garment
    (a band on the torso) is a garment, and the rest of the torso, coloured like the bare skin, is not shared."""
    rng = np.random.default_rng(5)
    names, groups = _random_groups(rng, 6000)
    shade = rng.random(6000) < np.where(groups["torso"] | groups["thighs"], 0.5, 0.3)
    resp = np.eye(2)[shade.astype(int)]
    feats = _mode_colours(rng, np.zeros(6000, int)) - 0.1 * shade[:, None] * [0, 0, 1]
    mode_class, member, _, _, _ = classify_modes(resp, groups, feats, SPEC)
    assert list(mode_class) == [SKIN, SKIN] and not member[:, 1:].any()
    app = Appearance(np.full(2, 0.5), np.zeros((2, 3)), np.repeat(np.eye(3)[None], 2, 0), mode_class, member)
    assert app.model_choice == "skin only" and list(app.classes) == [SKIN]
    band = groups["torso"] & (rng.random(6000) < 0.3)
    mode = np.where(band, 1, 0)
    feats = _mode_colours(rng, mode)
    mode_class, member, _, _, _ = classify_modes(np.eye(2)[mode], groups, feats, SPEC)
    assert list(mode_class) == [SKIN, UPPER] and list(member.sum(1)) == [1, 1]


def test_classify_modes_by_body_groups():
    rng = np.random.default_rng(2)
    names, groups = _random_groups(rng, 6000)
    mode = np.select([groups["head"] | groups["hands"] | groups["forearms"],
                      groups["torso"] | groups["upper_arms"], groups["thighs"] | groups["calves"]],
                     [0, 1, 2], 3)
    resp = np.eye(4)[mode] * 0.98 + 0.005
    feats = _mode_colours(rng, mode)
    mode_class, member, shares, got_names, _ = classify_modes(resp, groups, feats, SPEC)
    assert list(mode_class) == [SKIN, UPPER, LOWER, FURTHER]
    np.testing.assert_array_equal(member, np.eye(4, dtype=bool))
    assert got_names == names
    np.testing.assert_allclose(shares.sum(1), 1.0)
    with pytest.raises(UnderclothError):
        none = np.zeros(len(resp), bool)
        classify_modes(resp, {**groups, "head": none, "hands": none}, feats, SPEC)


def test_skin_coloured_shirt_mode_is_shared_with_upper():
    rng = np.random.default_rng(3)
    names, groups = _random_groups(rng, 6000)
    stripes = groups["torso"] & (rng.random(6000) < 0.3)
    mode = np.select([stripes, groups["head"] | groups["hands"] | groups["forearms"] | groups["torso"],
                      groups["upper_arms"], groups["thighs"] | groups["calves"]], [1, 0, 1, 2], 3)
    resp = np.eye(4)[mode]
    feats = _mode_colours(rng, mode)
    mode_class, member, _, _, distance = classify_modes(resp, groups, feats, SPEC)
    assert distance < 0.5 and not member[0, UPPER]
    shirt = (mode == 0) & groups["torso"]
    feats[shirt] += [0.03, -0.02, 0.08]
    mode_class, member, _, _, distance = classify_modes(resp, groups, feats, SPEC)
    assert list(mode_class) == [SKIN, UPPER, LOWER, FURTHER]
    assert distance > SPEC["skin_like_distance"] and member[0, SKIN] and member[0, UPPER]
    assert member[1:].sum() == 3
    rgb = np.array([[0.85, 0.62, 0.5], [0.15, 0.3, 0.75], [0.25, 0.25, 0.27], [0.9, 0.9, 0.2]])
    app = Appearance(np.full(4, 0.25), hsv_features(rgb), np.repeat(np.eye(3)[None] * 0.002, 4, 0),
                     mode_class, member)
    assert list(app.shared) == [True, False, False, False]
    costs = app.class_costs(rgb[:1])
    assert costs[0, SKIN] == pytest.approx(costs[0, UPPER], abs=1e-6)
    assert costs[0, LOWER] > costs[0, SKIN] + 5


def _toy_appearance():
    means = hsv_features(np.array([[0.85, 0.62, 0.5], [0.15, 0.3, 0.75], [0.1, 0.2, 0.6], [0.25, 0.25, 0.27]]))
    covs = np.repeat(np.eye(3)[None] * 0.002, 4, 0)
    return Appearance(np.array([0.3, 0.2, 0.2, 0.3]), means, covs, np.array([SKIN, UPPER, UPPER, LOWER]),
                      bic=np.array([3.0, 2.0, 1.0]), mode_shares=np.full((4, 2), 0.5),
                      group_names=("head", "torso"), point_cost_cap=8.0)


def test_class_costs_are_capped_posteriors():
    app = _toy_appearance()
    rgb = np.array([[0.85, 0.62, 0.5], [0.13, 0.25, 0.7], [0.25, 0.25, 0.27], [0.0, 1.0, 0.0]])
    costs = app.class_costs(rgb)
    assert costs.shape == (4, 3)
    assert np.all(costs >= 0) and np.all(costs <= 8.0)
    assert list(app.predict_class(rgb[:3])) == [SKIN, UPPER, LOWER]
    assert np.allclose(np.exp(-costs[:3]).sum(1), 1.0, atol=1e-3)


def test_save_load_roundtrip(tmp_path):
    app = _toy_appearance()
    app.save(tmp_path / "appearance.npz")
    back = load_appearance(tmp_path / "appearance.npz")
    for name in ("weights", "means", "covariances", "mode_class", "member", "bic", "mode_shares"):
        np.testing.assert_array_equal(getattr(back, name), getattr(app, name))
    assert back.group_names == app.group_names and back.point_cost_cap == app.point_cost_cap
    assert (tmp_path / "appearance.json").is_file()
    with pytest.raises(UnderclothError):
        load_appearance(tmp_path / "missing.npz")
