"""toolkit.fit.landmarks: given joints smoothed over time."""

import numpy as np

from toolkit.fit.landmarks import smooth_landmarks


def test_smoothing_removes_jitter_and_keeps_the_motion():
    t = np.arange(120) / 60.0
    truth = np.zeros((120, 2, 3))
    truth[:, 0, 0] = 0.3 * np.sin(2 * np.pi * t)  # a joint swinging 30 cm at 1 Hz
    truth[:, 1, 1] = 1.0 + t  # one moving at constant speed
    noisy = truth + np.random.default_rng(0).normal(0, 0.005, truth.shape)
    smooth = smooth_landmarks(noisy, t, 0.025)
    inner = slice(5, -5)
    before = np.linalg.norm(noisy - truth, axis=2)[inner].mean()
    after = np.linalg.norm(smooth - truth, axis=2)[inner].mean()
    assert after < 0.6 * before
    np.testing.assert_allclose(smooth_landmarks(truth, t, 0.025)[inner, 1], truth[inner, 1], atol=1e-9)
    np.testing.assert_array_equal(smooth_landmarks(noisy, t, 0.0), noisy)


def test_unknown_landmarks_are_filled_from_neighbours_only_within_reach():
    t = np.arange(10) / 60.0
    pos = np.ones((10, 1, 3))
    pos[4, 0] = np.nan
    out = smooth_landmarks(pos, t, 0.02)
    np.testing.assert_allclose(out[4, 0], 1.0)
    pos[:, 0] = np.nan
    assert np.isnan(smooth_landmarks(pos, t, 0.02)).all()


def test_the_ends_of_a_moving_joint_do_not_lag():
    """At the first and last frames (and beside a gap) the neighbours lie on one side: a joint moving at
    constant speed is kept where it is, not pulled towards its neighbours' mean."""
    t = np.arange(30) / 60.0
    pos = np.zeros((30, 1, 3))
    pos[:, 0, 0] = 1.5 * t  # a foot at 1.5 m/s
    pos[10:14, 0] = np.nan
    out = smooth_landmarks(pos, t, 0.025)
    known = np.isfinite(pos[:, 0, 0])
    np.testing.assert_allclose(out[known, 0, 0], pos[known, 0, 0], atol=1e-9)
    np.testing.assert_allclose(out[10:14, 0, 0], 1.5 * t[10:14], atol=1e-9)  # filled along the line
    lagged = np.exp(-0.5 * ((t[:8] - t[0]) / 0.025) ** 2)
    assert abs((lagged * pos[:8, 0, 0]).sum() / lagged.sum() - pos[0, 0, 0]) > 0.01  # what a mean would give
