"""Mesh operators for the generator: edge-split subdivision, vertex normals as a sparse product,
graph distances, and vertex clustering (the scanner's varying density)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from toolkit.geometry import mesh_edges


@dataclass
class Subdivision:
    """Linear n-fold edge-split subdivision: fine vertices = S @ base vertices (the surface is
    unchanged). S (Nf, Nb) sparse, faces (Ff, 3) of the fine mesh (column-major, so that each
    corner's column is contiguous), level n; coarse_faces (Fb, 3) the
    base triangles over the fine vertices at their corners; anchors (Nf, 3) per fine vertex the fine
    indices of the base corners it is interpolated from (repeated when fewer than 3)."""

    S: sp.csr_matrix
    faces: np.ndarray
    n: int
    coarse_faces: np.ndarray
    anchors: np.ndarray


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
    if (n_base + 1) ** 3 * (n + 1) ** 2 >= 2 ** 63:
        raise ValueError(f"subdivide: {n_base} base vertices at level {n} are too many for 64-bit keys")
    key = ((vid[:, 0] * (n_base + 1) + vid[:, 1]) * (n_base + 1) + vid[:, 2]) * (n + 1) ** 2 + wt[:, 0] * (n + 1) + wt[:, 1]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    inverse = inverse.reshape(m, L)
    uniq = np.concatenate([vid[first], wt[first]], axis=1)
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
    faces = np.asfortranarray(inverse[:, local].reshape(-1, 3))
    vid, weight = uniq[:, :3], uniq[:, 3]
    corners = np.full(n_base + 1, -1, np.int64)
    at_corner = np.flatnonzero(weight == n)
    corners[vid[at_corner, 0]] = at_corner
    anchors = corners[np.where(vid == n_base, vid[:, :1], vid)]
    return Subdivision(S=S, faces=faces, n=n, coarse_faces=corners[F], anchors=anchors)


class NormalOperator:
    """Area-weighted vertex normals of a fixed-topology mesh F (M, 3) over N vertices: face normals
    in float32 from per-coordinate gathers, summed onto the vertices by one sparse product."""

    def __init__(self, F: np.ndarray, n_vertices: int):
        self.F = np.asarray(F, dtype=np.int64)
        m = self.F.shape[0]
        self.corners = tuple(np.ascontiguousarray(self.F[:, k]) for k in range(3))
        self.incidence = sp.csr_matrix((np.ones(3 * m, np.float32), (self.F.reshape(-1), np.repeat(np.arange(m), 3))),
                                       shape=(n_vertices, m))

    def face_normals(self, V: np.ndarray) -> np.ndarray:
        """Unnormalised face normals (M, 3) float32 (length = twice the area)."""
        a, b, c = self.corners
        out = np.empty((a.size, 3), np.float32)
        e1, e2 = [], []
        for k in range(3):
            x = np.ascontiguousarray(V[:, k], dtype=np.float32)
            xa = x[a]
            e1.append(x[b] - xa)
            e2.append(x[c] - xa)
        for k in range(3):
            i, j = (k + 1) % 3, (k + 2) % 3
            np.subtract(e1[i] * e2[j], e1[j] * e2[i], out=out[:, k])
        return out

    def __call__(self, V: np.ndarray) -> np.ndarray:
        """Unit vertex normals (N, 3) float32 of vertices V (N, 3)."""
        n = self.incidence @ self.face_normals(V)
        n /= np.maximum(np.sqrt(np.einsum("nk,nk->n", n, n)), np.float32(1e-30))[:, None]
        return n


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse graph (N, N) of mesh edges weighted by their length."""
    e = mesh_edges(F)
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


def independent_set(A: sp.csr_matrix, seed: int = 0) -> np.ndarray:
    """A maximal independent set (N,) bool of the graph A (N, N): no two members are neighbours and
    every other vertex has a member neighbour (isolated vertices are members). Greedy in a fixed
    pseudo-random priority order, in rounds where every undecided vertex that outranks its undecided
    neighbours joins."""
    A = sp.csr_matrix(A)
    n = A.shape[0]
    priority = np.random.default_rng(seed).permutation(n).astype(np.int64)
    rows = np.flatnonzero(np.diff(A.indptr) > 0)
    member = np.zeros(n, bool)
    undecided = np.ones(n, bool)
    while undecided.any():
        p = np.where(undecided, priority, -1)
        best = np.full(n, -1, np.int64)
        best[rows] = np.maximum.reduceat(p[A.indices], A.indptr[rows])
        join = undecided & (p > best)
        member |= join
        undecided &= ~join & ~(A @ join.astype(np.float32) > 0)
    return member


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


def _groups(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Groups of equal values of key (K,) int, numbered in increasing order of value: (inverse (K,)
    each entry's group, order (K,) the entries sorted by group, starts (G,) where each group begins
    in `order`)."""
    order = np.argsort(key)
    k = key[order]
    new = np.empty(k.size, bool)
    new[:1] = True
    np.not_equal(k[1:], k[:-1], out=new[1:])
    inverse = np.empty(k.size, np.int64)
    inverse[order] = np.cumsum(new) - 1
    return inverse, order, np.flatnonzero(new)


def _sorted3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Element-wise sort of three arrays (K,): (smallest, middle, largest)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.minimum(lo, c), np.maximum(lo, np.minimum(hi, c)), np.maximum(hi, c)


@dataclass
class Clustering:
    """Vertices merged into clusters: cluster (N,) each vertex's cluster, n clusters, faces (M', 3)
    of the clustered mesh, order (N,) the vertices sorted by cluster and starts (n,) where each
    cluster begins in `order`."""

    cluster: np.ndarray
    n: int
    faces: np.ndarray
    order: np.ndarray
    starts: np.ndarray

    def mean(self, values: np.ndarray) -> np.ndarray:
        """Mean of per-vertex values (N, C) over each cluster -> (n, C)."""
        indptr = np.append(self.starts, self.order.size)
        weight = np.repeat(1.0 / np.diff(indptr), np.diff(indptr))
        return sp.csr_matrix((weight, self.order, indptr), shape=(self.n, self.order.size)) @ values

    def majority(self, labels: np.ndarray, n_labels: int) -> np.ndarray:
        """Most frequent label (n,) among each cluster's vertices (labels (N,) in 0..n_labels-1)."""
        counts = np.bincount(self.cluster * n_labels + labels, minlength=self.n * n_labels)
        return counts.reshape(self.n, n_labels).argmax(axis=1)


def cluster_vertices(V: np.ndarray, F: np.ndarray, size: np.ndarray, level: np.ndarray) -> Clustering:
    """Vertex clustering on grids of several cell sizes: vertex i falls in the grid of cell size
    size[level[i]] (size (L,) m, level (N,) int, -1 = the vertex stays on its own); vertices in the
    same cell of the same grid merge. The clustered faces have degenerate and repeated faces removed."""
    n = V.shape[0]
    merge = np.flatnonzero(level >= 0)
    if merge.size == 0:
        return Clustering(cluster=np.arange(n), n=n, faces=F, order=np.arange(n), starts=np.arange(n))
    alone = np.flatnonzero(level < 0)
    lv = level[merge].astype(np.int64)
    inv_size = 1.0 / np.asarray(size, dtype=np.float64)[lv]
    key = lv
    for k in range(3):
        q = np.floor(V[merge, k] * inv_size).astype(np.int64)
        q -= q.min()
        key = key * (int(q.max()) + 1) + q
    inverse, order, starts = _groups(key)
    cluster = np.empty(n, np.int64)
    cluster[alone] = np.arange(alone.size)
    cluster[merge] = alone.size + inverse
    m = alone.size + starts.size
    f = [cluster[F[:, k]] for k in range(3)]
    good = (f[0] != f[1]) & (f[1] != f[2]) & (f[2] != f[0])
    touched = level >= 0
    near = good & (touched[F[:, 0]] | touched[F[:, 1]] | touched[F[:, 2]])
    a, b, c = _sorted3(*(x[near] for x in f))
    _, f_order, f_starts = _groups((a * m + b) * m + c)
    first = np.flatnonzero(near)[np.sort(np.minimum.reduceat(f_order, f_starts))] if f_starts.size else f_starts
    kept = np.concatenate([np.flatnonzero(good & ~near), first])
    faces = np.empty((kept.size, 3), np.int64, order="F")
    for k in range(3):
        faces[:, k] = f[k][kept]
    return Clustering(cluster=cluster, n=m, faces=faces,
                      order=np.concatenate([alone, merge[order]]),
                      starts=np.concatenate([np.arange(alone.size), alone.size + starts]))
