"""Mesh operators for the generator: edge-split subdivision, vertex normals as a sparse product,
graph distances, and vertex clustering (the scanner's varying density)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra


@dataclass
class Subdivision:
    """Linear n-fold edge-split subdivision: fine vertices = S @ base vertices (the surface is
    unchanged). S (Nf, Nb) sparse, faces (Ff, 3) of the fine mesh, level n."""

    S: sp.csr_matrix
    faces: np.ndarray
    n: int


def subdivide(F: np.ndarray, n_base: int, n: int) -> Subdivision:
    """Split every edge of the triangles F (M, 3) over n_base vertices into n segments."""
    F = np.asarray(F, dtype=np.int64)
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    ii, jj = ii[keep], jj[keep]
    kk = n - ii - jj
    lattice = -np.ones((n + 1, n + 1), np.int64)
    lattice[ii, jj] = np.arange(ii.size)
    w = np.stack([kk, ii, jj], axis=1)
    m, L = F.shape[0], ii.size
    vid = np.broadcast_to(F[:, None, :], (m, L, 3))
    wt = np.broadcast_to(w[None], (m, L, 3))
    vid = np.where(wt > 0, vid, n_base)
    order = np.argsort(vid, axis=2, kind="stable")
    vid = np.take_along_axis(vid, order, 2).reshape(-1, 3)
    wt = np.take_along_axis(wt, order, 2).reshape(-1, 3)
    keys = np.concatenate([vid, wt], axis=1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(m, L)
    rows = np.repeat(np.arange(uniq.shape[0]), 3)
    cols, vals = uniq[:, :3].reshape(-1), uniq[:, 3:].reshape(-1) / n
    nz = vals > 0
    S = sp.csr_matrix((vals[nz], (rows[nz], cols[nz])), shape=(uniq.shape[0], n_base))
    ui, uj = (g.reshape(-1) for g in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    up = (ui + uj) <= n - 1
    a, b = ui[up], uj[up]
    tri_up = np.stack([lattice[a, b], lattice[a + 1, b], lattice[a, b + 1]], axis=1)
    dn = (ui + uj) <= n - 2
    a, b = ui[dn], uj[dn]
    tri_dn = np.stack([lattice[a + 1, b], lattice[a + 1, b + 1], lattice[a, b + 1]], axis=1)
    local = np.concatenate([tri_up, tri_dn])
    faces = inverse[:, local].reshape(-1, 3)
    return Subdivision(S=S, faces=faces, n=n)


class NormalOperator:
    """Area-weighted vertex normals of a fixed-topology mesh F (M, 3) over N vertices, as one
    sparse product per call."""

    def __init__(self, F: np.ndarray, n_vertices: int):
        self.F = np.asarray(F, dtype=np.int64)
        m = self.F.shape[0]
        self.incidence = sp.csr_matrix((np.ones(3 * m), (self.F.reshape(-1), np.repeat(np.arange(m), 3))),
                                       shape=(n_vertices, m))

    def face_normals(self, V: np.ndarray) -> np.ndarray:
        """Unnormalised face normals (M, 3) (length = twice the area)."""
        V = V.astype(np.float32)
        a, b, c = V[self.F[:, 0]], V[self.F[:, 1]], V[self.F[:, 2]]
        return np.cross(b - a, c - a).astype(np.float64)

    def __call__(self, V: np.ndarray) -> np.ndarray:
        """Unit vertex normals (N, 3) of vertices V (N, 3)."""
        n = self.incidence @ self.face_normals(V)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse graph (N, N) of mesh edges weighted by their length."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    length = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    g = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(V.shape[0], V.shape[0]))
    return (g + g.T).tocsr()


def distance_from(graph: sp.csr_matrix, sources: np.ndarray, limit: float) -> np.ndarray:
    """Graph (edge-path) distance (N,) from the source vertices (N,) bool, capped at `limit`."""
    idx = np.flatnonzero(sources)
    if idx.size == 0:
        return np.full(graph.shape[0], limit)
    d = dijkstra(graph, directed=False, indices=idx, min_only=True, limit=limit)
    return np.minimum(d, limit)


def adjacency(F: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (N, N) float32 of the mesh edges of F (M, 3)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(e.shape[0], np.float32), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    A = (A + A.T).tocsr()
    A.data[:] = 1.0
    return A


def smooth_vertex_field(F: np.ndarray, n_vertices: int, values: np.ndarray, iterations: int) -> np.ndarray:
    """Average a per-vertex field (N, ...) over one-ring neighbourhoods `iterations` times."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    A = ((A + A.T) > 0).astype(np.float64) + sp.identity(n_vertices)
    A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
    out = values
    for _ in range(iterations):
        out = A @ out
    return out


def cluster_vertices(V: np.ndarray, F: np.ndarray, cell: np.ndarray):
    """Vertex clustering with a per-vertex cell size (N,) (0 = the vertex stays on its own): vertices
    whose cells (and sizes) coincide merge into their mean. Returns (cluster (N,) index of each
    vertex's cluster, n_clusters, faces (M', 3) of the clustered mesh with degenerate and repeated
    faces removed)."""
    n = V.shape[0]
    merge = np.flatnonzero(cell > 0)
    cluster = np.arange(n)
    if merge.size == 0:
        return cluster, n, F
    levels, level = np.unique(cell[merge], return_inverse=True)
    q = np.floor(V[merge] / levels[level][:, None]).astype(np.int64)
    q -= q.min(axis=0)
    key = ((level.astype(np.int64) * (1 << 20) + q[:, 0]) * (1 << 20) + q[:, 1]) * (1 << 20) + q[:, 2]
    _, inverse = np.unique(key, return_inverse=True)
    alone = np.flatnonzero(cell <= 0)
    cluster[alone] = np.arange(alone.size)
    cluster[merge] = alone.size + inverse.reshape(-1)
    m = alone.size + int(inverse.max()) + 1
    touched = np.zeros(n, bool)
    touched[merge] = True
    f = cluster[F]
    good = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    near = good & touched[F].any(axis=1)
    canon = np.sort(f[near], axis=1)
    _, keep = np.unique((canon[:, 0] * m + canon[:, 1]) * m + canon[:, 2], return_index=True)
    return cluster, m, np.concatenate([f[good & ~near], f[near][np.sort(keep)]])


def cluster_mean(cluster: np.ndarray, n_clusters: int, values: np.ndarray) -> np.ndarray:
    """Mean of per-vertex values (N, C) over each cluster -> (n_clusters, C)."""
    counts = np.bincount(cluster, minlength=n_clusters).astype(np.float64)
    out = np.stack([np.bincount(cluster, weights=values[:, c], minlength=n_clusters)
                    for c in range(values.shape[1])], axis=1)
    return out / counts[:, None]


def cluster_majority(cluster: np.ndarray, n_clusters: int, labels: np.ndarray, n_labels: int) -> np.ndarray:
    """Most frequent label (n_clusters,) among each cluster's vertices (labels (N,) in 0..n_labels-1)."""
    counts = np.bincount(cluster * n_labels + labels, minlength=n_clusters * n_labels)
    return counts.reshape(n_clusters, n_labels).argmax(axis=1)
