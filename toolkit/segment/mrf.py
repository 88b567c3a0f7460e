"""Potts MRF on a general graph, minimised by alpha expansion with one PyMaxflow cut per move.

Energy of a labelling x (N,) over L labels:

    E(x) = sum_i unary[i, x_i] + sum_(p,q) w_pq [x_p != x_q]

An expansion move on label a lets every node either keep its label or switch
to a; for Potts (a metric) the move's binary energy is submodular and one
max-flow finds the best move exactly. Sweeps over all labels repeat until no
move lowers the energy; the result is within a factor 2 of the optimum
(Boykov, Veksler, Zabih 2001) and exact for two labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import maxflow
import numpy as np


@dataclass
class MRFResult:
    """Labels (N,) int, their energy, the energy after every accepted move (starting with the initial one)."""

    labels: np.ndarray
    energy: float
    energies: list[float] = field(default_factory=list)
    n_moves: int = 0
    n_sweeps: int = 0


def potts_energy(unary: np.ndarray, edges: np.ndarray, weights, labels: np.ndarray) -> float:
    """Energy of `labels` (N,) under unary (N, L), edges (E, 2) and Potts weights (E,) or a scalar."""
    labels = np.asarray(labels)
    data = unary[np.arange(unary.shape[0]), labels].sum()
    cut = labels[edges[:, 0]] != labels[edges[:, 1]]
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (edges.shape[0],))
    return float(data + w[cut].sum())


def expansion_move(unary: np.ndarray, edges: np.ndarray, weights: np.ndarray,
                   labels: np.ndarray, alpha: int) -> np.ndarray:
    """Best labelling (N,) reachable from `labels` by switching any subset of nodes to `alpha`.

    Node on the sink side = takes alpha. Pairwise terms per edge (p, q) with
    current labels a, b: E00 = w[a!=b], E01 = w[a!=alpha], E10 = w[b!=alpha],
    E11 = 0, written as E00 + (E10-E00) y_p - E10 y_q + (E01+E10-E00) (1-y_p) y_q.
    """
    n = unary.shape[0]
    p, q = edges[:, 0], edges[:, 1]
    a, b = labels[p], labels[q]
    e00 = weights * (a != b)
    e01 = weights * (a != alpha)
    e10 = weights * (b != alpha)
    lam = e01 + e10 - e00
    idx = np.arange(n)
    cost_alpha = unary[:, alpha] + np.bincount(p, e10 - e00, minlength=n) - np.bincount(q, e10, minlength=n)
    cost_keep = unary[idx, labels].astype(np.float64, copy=True)
    shift = np.minimum(cost_alpha, cost_keep)
    g = maxflow.Graph[float](n, int(np.count_nonzero(lam > 0)))
    nodes = g.add_nodes(n)
    keep = lam > 0
    if np.any(keep):
        g.add_edges(nodes[p[keep]], nodes[q[keep]], lam[keep], np.zeros(int(keep.sum())))
    g.add_grid_tedges(nodes, cost_alpha - shift, cost_keep - shift)
    g.maxflow()
    take = g.get_grid_segments(nodes)
    return np.where(take, alpha, labels)


def alpha_expansion(unary: np.ndarray, edges: np.ndarray, weights=1.0, init: np.ndarray | None = None,
                    max_sweeps: int = 20, tol: float = 1e-9) -> MRFResult:
    """Minimise the Potts energy by alpha expansion sweeps until no move improves it.

    unary (N, L) finite costs, edges (E, 2) int node pairs, weights (E,) or a
    scalar >= 0, init (N,) starting labels (default: argmin of the unary).
    """
    unary = np.asarray(unary, dtype=np.float64)
    if unary.ndim != 2 or not np.all(np.isfinite(unary)):
        raise ValueError("unary must be a finite (N, L) array")
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (edges.shape[0],)).copy()
    if np.any(w < 0):
        raise ValueError("Potts weights must be non-negative")
    labels = np.argmin(unary, axis=1) if init is None else np.asarray(init, dtype=np.int64).copy()
    energy = potts_energy(unary, edges, w, labels)
    result = MRFResult(labels, energy, [energy])
    n_labels = unary.shape[1]
    if n_labels < 2:
        return result
    for sweep in range(max_sweeps):
        improved = False
        for alpha in range(n_labels):
            proposal = expansion_move(unary, edges, w, labels, alpha)
            new_energy = potts_energy(unary, edges, w, proposal)
            result.n_moves += 1
            if new_energy < energy - tol * max(1.0, abs(energy)):
                labels, energy, improved = proposal, new_energy, True
                result.energies.append(energy)
        result.n_sweeps = sweep + 1
        if not improved:
            break
    result.labels, result.energy = labels, energy
    return result
