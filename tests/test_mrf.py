"""Alpha expansion against brute force on small random graphs."""

import itertools

import numpy as np
import pytest

from toolkit.segment.mrf import alpha_expansion, expansion_move, potts_energy


def _random_graph(rng, n, n_labels, p_edge=0.4, w_scale=1.0):
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    edges = pairs[rng.random(len(pairs)) < p_edge]
    unary = rng.random((n, n_labels)) * 3.0
    weights = rng.random(len(edges)) * w_scale
    return unary, edges, weights


def _all_energies(unary, edges, weights):
    n, n_labels = unary.shape
    X = np.array(list(itertools.product(range(n_labels), repeat=n)))
    data = unary[np.arange(n)[None, :], X].sum(1)
    cut = X[:, edges[:, 0]] != X[:, edges[:, 1]]
    return X, data + cut @ weights


def test_two_labels_exact():
    rng = np.random.default_rng(0)
    for _ in range(40):
        unary, edges, weights = _random_graph(rng, 9, 2, w_scale=2.0)
        _, energies = _all_energies(unary, edges, weights)
        res = alpha_expansion(unary, edges, weights)
        assert res.energy == pytest.approx(energies.min(), abs=1e-9)


def test_multilabel_within_bound_and_mostly_optimal():
    rng = np.random.default_rng(1)
    exact = 0
    trials = 30
    for _ in range(trials):
        unary, edges, weights = _random_graph(rng, 7, 3, w_scale=1.5)
        _, energies = _all_energies(unary, edges, weights)
        res = alpha_expansion(unary, edges, weights)
        assert res.energy <= 2.0 * energies.min() + 1e-9
        exact += res.energy <= energies.min() + 1e-9
    assert exact >= 0.8 * trials


def test_energy_never_increases_and_reported_energy_is_true():
    rng = np.random.default_rng(2)
    for _ in range(20):
        unary, edges, weights = _random_graph(rng, 30, 4, p_edge=0.2, w_scale=2.0)
        init = rng.integers(0, 4, 30)
        res = alpha_expansion(unary, edges, weights, init=init)
        assert np.all(np.diff(res.energies) < 0)
        assert res.energies[0] == pytest.approx(potts_energy(unary, edges, weights, init))
        assert res.energy == pytest.approx(potts_energy(unary, edges, weights, res.labels))


def test_expansion_move_is_the_best_move():
    rng = np.random.default_rng(3)
    n, n_labels = 8, 3
    for _ in range(15):
        unary, edges, weights = _random_graph(rng, n, n_labels, w_scale=2.0)
        labels = rng.integers(0, n_labels, n)
        for alpha in range(n_labels):
            move = expansion_move(unary, edges, weights, labels, alpha)
            assert np.all((move == labels) | (move == alpha))
            masks = np.array(list(itertools.product([False, True], repeat=n)))
            best = min(potts_energy(unary, edges, weights, np.where(m, alpha, labels)) for m in masks)
            assert potts_energy(unary, edges, weights, move) == pytest.approx(best, abs=1e-9)


def test_converged_labelling_has_no_improving_expansion():
    rng = np.random.default_rng(4)
    unary, edges, weights = _random_graph(rng, 40, 4, p_edge=0.15, w_scale=3.0)
    res = alpha_expansion(unary, edges, weights)
    for alpha in range(4):
        move = expansion_move(unary, edges, weights, res.labels, alpha)
        assert potts_energy(unary, edges, weights, move) >= res.energy - 1e-9


def test_strong_smoothness_gives_one_label_on_a_connected_chain():
    rng = np.random.default_rng(5)
    n = 50
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    unary = rng.random((n, 3))
    res = alpha_expansion(unary, edges, 100.0)
    assert np.unique(res.labels).size == 1
    assert res.labels[0] == np.argmin(unary.sum(0))


def test_rejects_negative_weights_and_nonfinite_unary():
    unary = np.zeros((3, 2))
    edges = np.array([[0, 1], [1, 2]])
    with pytest.raises(ValueError):
        alpha_expansion(unary, edges, -1.0)
    unary[0, 0] = np.inf
    with pytest.raises(ValueError):
        alpha_expansion(unary, edges, 1.0)
