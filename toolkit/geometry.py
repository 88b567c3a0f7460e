"""Closest points, ray casting, neighbours, normals and geodesic fields: the one module that talks
to Open3D's raycasting scene and KD-trees and to potpourri3d.

Everything is float64 in and out; Open3D gets float32 coordinates relative to
the mesh's centre (so millimetre-sized coordinates keep their precision), and
results are recomputed in float64 from barycentric coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


@dataclass
class Closest:
    """Closest points on a mesh for P queries.

    points (P, 3) closest surface points; face (P,) int triangle ids; bary
    (P, 3) barycentric weights of the triangle's corners (points = sum_k
    bary[:, k] V[F[face, k]]); normal (P, 3) unit face normals; dist (P,)
    Euclidean distances from the queries.
    """

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    dist: np.ndarray


def face_normals(V: np.ndarray, F: np.ndarray, unit: bool = True) -> np.ndarray:
    """Normals (F, 3) of triangles F (F, 3) over vertices V (N, 3); unit, or area-scaled x2 when `unit` is False."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    if not unit:
        return n
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def vertex_normals(V: np.ndarray, F: np.ndarray, area_normals: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) of a triangle mesh; zero rows for vertices in no face.

    area_normals (F, 3): the faces' area-scaled normals when already computed.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    fn = np.repeat(face_normals(V, F, unit=False) if area_normals is None else area_normals, 3, axis=0)
    idx = F.ravel()
    n = np.stack([np.bincount(idx, weights=fn[:, c], minlength=len(V)) for c in range(3)], axis=1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros(n.shape), where=norm > 0)  # float even for no faces


def mesh_edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of triangles F (F, 3), each row sorted (i < j), rows sorted."""
    F = np.asarray(F, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    if len(e) == 0:
        return np.zeros((0, 2), np.int64)
    n = int(e.max()) + 1
    key = np.sort(e[:, 0] * n + e[:, 1])
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    return np.column_stack([key // n, key % n])


def outside_mask(q: np.ndarray, closest: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(P,) bool: True where query q (P, 3) lies on the side its closest point's normal (P, 3) points to."""
    return np.einsum("ij,ij->i", np.asarray(q) - np.asarray(closest), np.asarray(normals)) > 0


class MeshQuery:
    """Closest-point queries against a fixed triangle mesh V (N, 3), F (F, 3); build once, query often."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import open3d as o3d

        self.V = np.asarray(V, dtype=np.float64)
        self.F = np.asarray(F, dtype=np.int64)
        if self.F.ndim != 2 or self.F.shape[1] != 3 or len(self.F) == 0:
            raise ValueError(f"MeshQuery needs a non-empty (F, 3) face array, got {self.F.shape}")
        self.centre = self.V.mean(axis=0)
        self.face_normals = face_normals(self.V, self.F)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((self.V - self.centre).astype(np.float32)),
                                  o3d.core.Tensor(self.F.astype(np.uint32)))
        self._o3d = o3d

    def closest(self, points: np.ndarray) -> Closest:
        """Closest surface points of queries (P, 3)."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ans = self._scene.compute_closest_points(
            self._o3d.core.Tensor((q - self.centre).astype(np.float32)))
        face = ans["primitive_ids"].numpy().astype(np.int64)
        uv = ans["primitive_uvs"].numpy().astype(np.float64)
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
        corners = self.V[self.F[face]]
        p = np.einsum("pk,pkc->pc", bary, corners)
        return Closest(points=p, face=face, bary=bary, normal=self.face_normals[face],
                       dist=np.linalg.norm(q - p, axis=1))

    def interpolate(self, values: np.ndarray, closest: Closest) -> np.ndarray:
        """Interpolate per-vertex values (N,) or (N, k) at closest points; returns (P,) or (P, k)."""
        values = np.asarray(values)
        corner = values[self.F[closest.face]]
        if values.ndim == 1:
            return np.einsum("pk,pk->p", closest.bary, corner)
        return np.einsum("pk,pkc->pc", closest.bary, corner)


class PointIndex:
    """Nearest-neighbour queries against a fixed point set (P, 3); build once, query often.

    k-nearest queries use Open3D's NearestNeighborSearch on float32
    coordinates relative to the centre (distances good to ~1e-7 of the
    coordinates; measured faster than scipy's cKDTree for queries away from
    the points, as fast near them, see eval.bench.bm_geometry); radius queries use
    a cKDTree built on first use.
    """

    def __init__(self, points: np.ndarray):
        import open3d as o3d

        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(self.points) == 0:
            raise ValueError("PointIndex needs at least one point")
        self.centre = self.points.mean(axis=0)
        self._o3d = o3d
        self._nns = o3d.core.nns.NearestNeighborSearch(
            o3d.core.Tensor((self.points - self.centre).astype(np.float32)))
        self._nns.knn_index()
        self._tree = None

    def nearest(self, q: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k nearest points, nearest first: (Q,) each for k = 1, else (Q, k)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        k_eff = min(k, len(self.points))
        if len(q) == 0:
            shape = (0,) if k == 1 else (0, k_eff)
            return np.zeros(shape), np.zeros(shape, dtype=np.int64)
        idx, d2 = self._nns.knn_search(self._o3d.core.Tensor((q - self.centre).astype(np.float32)), k_eff)
        idx = idx.numpy().astype(np.int64).reshape(len(q), k_eff)
        dist = np.sqrt(d2.numpy().astype(np.float64).reshape(len(q), k_eff))
        if k == 1:
            return dist[:, 0], idx[:, 0]
        return dist, idx

    def within(self, q: np.ndarray, radius: float) -> list[np.ndarray]:
        """Indices of the points within `radius` of each query (Q lists of int arrays)."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        return [np.asarray(i, dtype=np.int64)
                for i in self._tree.query_ball_point(q, radius, workers=-1)]


@dataclass
class RayHits:
    """Ray-cast results for R rays: t_hit (R,) (inf on a miss), face (R,) int (-1 on a miss),
    bary (R, 3) barycentric weights of the face's corners, normal (R, 3) unit face normals."""

    t_hit: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    normal: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t_hit)


class RayScene:
    """First-hit ray casting against a fixed triangle mesh V (N, 3), F (M, 3); build once, cast many
    batches of rays (Open3D gets float32 coordinates relative to the mesh's centre)."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import open3d as o3d

        V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
        self.centre = V.mean(axis=0) if len(V) else np.zeros(3)
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((V - self.centre).astype(np.float32)),
                                  o3d.core.Tensor(np.asarray(F).astype(np.uint32).reshape(-1, 3)))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """First intersections of rays origins (R, 3) + t directions (R, 3) (unit) with the mesh."""
        rays = np.concatenate([np.asarray(origins, dtype=np.float64) - self.centre, directions], axis=1)
        out = self._scene.cast_rays(self._o3d.core.Tensor(rays.astype(np.float32)))
        t = out["t_hit"].numpy().astype(np.float64)
        face = out["primitive_ids"].numpy().astype(np.int64)
        uv = out["primitive_uvs"].numpy().astype(np.float64)
        face[~np.isfinite(t)] = -1
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
        return RayHits(t_hit=t, face=face, bary=bary, normal=out["primitive_normals"].numpy().astype(np.float64))


def cast_rays(V: np.ndarray, F: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> RayHits:
    """First intersections of rays (R, 3) origins + t directions with the mesh V (N, 3), F (M, 3)."""
    return RayScene(V, F).cast(origins, directions)


def mesh_components(F: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Connected components of a triangle mesh: (count, (N,) label per vertex; lone vertices get their own)."""
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    rows, cols = F[:, [0, 1]].ravel(), F[:, [1, 2]].ravel()
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(graph, directed=False)


class GeodesicField:
    """Geodesic distances on a triangle mesh V (N, 3), F (F, 3) by the heat method; build once, query often.

    Vertices in no (non-degenerate) face, and vertices on components without a
    source, get distance inf.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, t_coef: float = 1.0):
        import potpourri3d as pp3d

        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        self.n_vertices = len(V)
        area2 = np.linalg.norm(face_normals(V, F, unit=False), axis=1) if len(F) else np.zeros(0)
        F = F[area2 > 1e-12 * max(np.ptp(V, axis=0).max(), 1e-12) ** 2]
        used = np.zeros(len(V), dtype=bool)
        used[F.ravel()] = True
        self.used = used
        self.compact_index = np.full(len(V), -1, dtype=np.int64)
        self.compact_index[used] = np.arange(used.sum())
        self.F = self.compact_index[F]
        self.edges = mesh_edges(self.F)
        _, self.component = mesh_components(self.F, int(used.sum()))
        self._solver = pp3d.MeshHeatMethodDistanceSolver(V[used], self.F, t_coef=t_coef) if len(F) else None

    def distance(self, source_mask: np.ndarray) -> np.ndarray:
        """(N,) geodesic distance from the vertices where source_mask (N,) bool is True (0 on them).

        The heat flows from the region's boundary (its vertices with a neighbour outside it): from every
        vertex of a wide region (a scan's skin: hands, head, feet) the heat method's distance, shifted to
        zero mean over its sources, comes out about the region's radius too far outside it (6-7 cm from
        the feet or hands of a body mesh)."""
        source_mask = np.asarray(source_mask, dtype=bool)
        if source_mask.shape != (self.n_vertices,):
            raise ValueError(f"source_mask must have shape ({self.n_vertices},), got {source_mask.shape}")
        out = np.full(self.n_vertices, np.inf)
        inside = source_mask[self.used]
        if not inside.any() or self._solver is None:
            return out
        cut = inside[self.edges[:, 0]] != inside[self.edges[:, 1]]
        edge_ends = self.edges[cut].ravel()
        boundary = np.unique(edge_ends[inside[edge_ends]])
        d = np.full(len(inside), np.inf)
        if len(boundary):
            d = np.asarray(self._solver.compute_distance_multisource(boundary), dtype=np.float64)
            d[~np.isin(self.component, np.unique(self.component[boundary]))] = np.inf
        d[inside] = 0.0
        out[self.used] = d
        return out
