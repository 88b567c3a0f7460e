"""Geometry queries against brute-force numpy references on small meshes."""

import numpy as np
import pytest

from toolkit.geometry import (GeodesicField, MeshQuery, PointIndex, RayScene, cast_rays, face_normals,
                              mesh_components, mesh_edges, outside_mask, vertex_normals)



def closest_on_triangles(q, A, B, C):
    """Brute-force closest points (Q, T, 3) of queries (Q, 3) on triangles (T, 3) each, by region tests
    (Ericson, Real-Time Collision Detection 5.1.5)."""
    q = q[:, None, :]
    ab, ac, ap = B - A, C - A, q - A
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = q - B
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = q - C
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        res = A + ab * v[..., None] + ac * w[..., None]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [
        ((d1 <= 0) & (d2 <= 0), A),
        ((d3 >= 0) & (d4 <= d3), B),
        ((d6 >= 0) & (d5 <= d6), C),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), A + ab * t_ab[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), A + ac * t_ac[..., None]),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), B + (C - B) * t_bc[..., None]),
    ]
    out = res
    done = np.zeros(out.shape[:2], dtype=bool)
    for mask, value in cases:
        m = mask & ~done
        out = np.where(m[..., None], np.broadcast_to(value, out.shape), out)
        done |= m
    return out


@pytest.fixture(scope="module")
def mesh(ellipsoid):
    V, F = ellipsoid(10, 14)
    V = V + np.random.default_rng(0).normal(scale=0.005, size=V.shape)
    return V, F


def test_closest_matches_brute_force(mesh):
    V, F = mesh
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.2, 1.2, size=(300, 3)) * [0.4, 1, 0.3]
    res = MeshQuery(V, F).closest(q)
    cand = closest_on_triangles(q, V[F[:, 0]], V[F[:, 1]], V[F[:, 2]])
    d = np.linalg.norm(cand - q[:, None], axis=-1)
    ref = d.min(axis=1)
    assert np.allclose(res.dist, ref, atol=2e-6)
    assert np.allclose(np.linalg.norm(res.points - q, axis=1), res.dist)
    assert np.allclose(res.points, np.einsum("pk,pkc->pc", res.bary, V[F[res.face]]))
    assert (res.bary >= -1e-5).all() and np.allclose(res.bary.sum(1), 1)
    assert np.allclose(d[np.arange(len(q)), res.face], ref, atol=2e-6)
    assert np.allclose(res.normal, face_normals(V, F)[res.face])


def test_closest_keeps_precision_in_millimetres(mesh):
    V, F = mesh
    Vmm = V * 1000 + [5000.0, 2000.0, -3000.0]
    q = Vmm[::7] + 3.0 * vertex_normals(V, F)[::7]
    res = MeshQuery(Vmm, F).closest(q)
    assert res.dist.dtype == np.float64
    assert np.allclose(res.dist, 3.0, atol=0.05)


def ray_triangle_t(o, d, A, B, C):
    """Brute-force ray parameters (R, T) of rays o + t d (R, 3) against triangles (T, 3) each (Moller-Trumbore;
    inf where a ray misses a triangle or meets it behind its origin)."""
    e1, e2 = (B - A)[None], (C - A)[None]
    p = np.cross(d[:, None], e2)
    det = (e1 * p).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = o[:, None] - A[None]
        u = (s * p).sum(-1) / det
        q = np.cross(s, e1)
        v = (d[:, None] * q).sum(-1) / det
        t = (e2 * q).sum(-1) / det
    ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf)


def test_ray_scene_matches_brute_force_in_millimetres(mesh):
    V, F = mesh
    offset = np.array([5000.0, 2000.0, -3000.0])
    Vmm = V * 1000 + offset
    rng = np.random.default_rng(3)
    target = rng.uniform(-1, 1, size=(400, 3)) * [300, 1000, 250]
    origin = rng.normal(size=(400, 3))
    origin = 3000 * origin / np.linalg.norm(origin, axis=1, keepdims=True)
    d = target - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = RayScene(Vmm, F).cast(origin + offset, d)
    t = ray_triangle_t(origin / 1000, d, V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]) * 1000
    ref = t.min(axis=1)
    hit = np.isfinite(ref)
    assert 50 < hit.sum() < 350, "some rays hit, some miss"
    assert np.array_equal(hits.hit, hit) and (hits.face[~hit] == -1).all()
    assert np.allclose(hits.t_hit[hit], ref[hit], atol=0.01), "hundredths of a millimetre far from the origin"
    assert np.array_equal(hits.face[hit], t[hit].argmin(axis=1))
    point = np.einsum("rk,rkc->rc", hits.bary[hit], Vmm[F[hits.face[hit]]])
    assert np.allclose(point, origin[hit] + offset + hits.t_hit[hit, None] * d[hit], atol=0.01)
    assert np.allclose(hits.normal[hit], face_normals(V, F)[hits.face[hit]], atol=1e-5)
    again = cast_rays(Vmm, F, origin + offset, d)
    assert np.array_equal(again.t_hit, hits.t_hit)


def test_interpolate_vertex_values(mesh):
    V, F = mesh
    mq = MeshQuery(V, F)
    res = mq.closest(V[:50] * 1.01)
    assert np.allclose(mq.interpolate(V, res), res.points)
    assert mq.interpolate(V[:, 0], res).shape == (50,)


def test_vertex_normals_area_weighted():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2], [5, 5, 5]], float)
    F = np.array([[0, 1, 2], [0, 3, 1]])
    n = vertex_normals(V, F)
    ref0 = np.array([0, 0, 0.5]) + np.array([0, 1.0, 0])
    assert np.allclose(n[0], ref0 / np.linalg.norm(ref0))
    assert np.allclose(n[2], [0, 0, 1]) and np.allclose(n[3], [0, 1, 0])
    assert np.allclose(n[4], 0)


def test_vertex_normals_outward_on_ellipsoid(mesh):
    V, F = mesh
    n = vertex_normals(V, F)
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert (np.einsum("ij,ij->i", n, V) > 0).all()


def test_outside_mask(mesh):
    V, F = mesh
    n = vertex_normals(V, F)
    q = np.vstack([V + 0.02 * n, V - 0.02 * n])
    res = MeshQuery(V, F).closest(q)
    out = outside_mask(q, res.points, res.normal)
    assert out[:len(V)].all() and not out[len(V):].any()


def test_mesh_edges_unique_and_complete(ellipsoid):
    F = np.array([[0, 1, 2], [2, 1, 3], [3, 1, 1]])
    e = mesh_edges(F)
    assert e.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    V, F = ellipsoid(6, 8)
    e = mesh_edges(F)
    assert len(e) == len(V) + len(F) - 2


def test_point_index_matches_brute_force():
    rng = np.random.default_rng(2)
    P, q = rng.normal(size=(500, 3)), rng.normal(size=(200, 3))
    d_all = np.linalg.norm(q[:, None] - P[None], axis=-1)
    index = PointIndex(P)
    dist, idx = index.nearest(q)
    assert np.array_equal(idx, d_all.argmin(1)) and np.allclose(dist, d_all.min(1))
    dist, idx = index.nearest(q, k=5)
    assert dist.shape == (200, 5) and np.allclose(dist, np.sort(d_all, 1)[:, :5])
    dist, idx = PointIndex(P[:1]).nearest(q, k=3)
    assert dist.shape == (200, 1)
    inside = index.within(q[:3], 0.5)
    assert [set(i) for i in inside] == [set(np.flatnonzero(d_all[j] <= 0.5)) for j in range(3)]


def test_components(ellipsoid):
    V, F = ellipsoid(6, 8)
    F2 = np.vstack([F, F + len(V)])
    n, comp = mesh_components(F2, 2 * len(V) + 1)
    assert n == 3 and len(np.unique(comp[:len(V)])) == 1 and comp[0] != comp[len(V)]


def test_geodesic_on_plane_is_euclidean():
    n = 41
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    F = np.vstack([np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
                   np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3)])
    src = np.zeros(n * n, bool)
    src[idx[20, 20]] = True
    d = GeodesicField(V, F).distance(src)
    ref = np.linalg.norm(V - V[idx[20, 20]], axis=1)
    assert d[src] == 0
    assert np.abs(d - ref).mean() < 0.02


def test_geodesic_from_a_wide_region_is_the_distance_to_its_edge():
    """From a disc of radius 0.2 (a scan's skin: a hand, the feet) the distance outside is to the disc's
    edge; the heat method from every vertex of the disc came out about its radius too far (6-7 cm off
    the feet and hands of a body mesh)."""
    n = 61
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    F = np.vstack([np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
                   np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3)])
    r = np.linalg.norm(V[:, :2], axis=1)
    d = GeodesicField(V, F).distance(r <= 0.2)
    assert np.all(d[r <= 0.2] == 0)
    ring = (r > 0.3) & (r < 0.6)
    assert np.abs(d[ring] - (r[ring] - 0.2)).mean() < 0.02


def test_geodesic_components_and_unreferenced(ellipsoid):
    V, F = ellipsoid(8, 10)
    V2 = np.vstack([V, V + [3.0, 0, 0], [[9.0, 9, 9]]])
    F2 = np.vstack([F, F + len(V)])
    field = GeodesicField(V2, F2)
    src = np.zeros(len(V2), bool)
    src[0] = True
    d = field.distance(src)
    assert np.isfinite(d[:len(V)]).all() and np.isinf(d[len(V):]).all()
    assert d[0] == 0 and d[len(V) - 1] > 1.5
    assert np.isinf(field.distance(np.zeros(len(V2), bool))).all()
    with pytest.raises(ValueError):
        field.distance(src[:-1])


def test_point_index_precision_in_millimetres():
    rng = np.random.default_rng(4)
    P = rng.normal(scale=300.0, size=(2000, 3)) + [4000.0, 1000.0, -2500.0]
    q = P[:100] + rng.normal(scale=2.0, size=(100, 3))
    dist, idx = PointIndex(P).nearest(q)
    ref = np.linalg.norm(q[:, None] - P[None], axis=-1)
    assert dist.dtype == np.float64 and np.array_equal(idx, ref.argmin(1))
    assert np.allclose(dist, ref.min(1), atol=1e-3)
