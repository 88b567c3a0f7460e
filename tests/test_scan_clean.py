"""Scan units, outward normals, cleaning and downsampling."""

import logging

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.scan import (Scan, clean_scan, cleaning_settings, downsample, estimate_point_normals, read_scan,
                          write_ply)

def test_units_inferred_and_logged(tmp_path, caplog, person_mesh_mm):
    V, F = person_mesh_mm(40, 60)
    write_ply(tmp_path / "mm.ply", V, F)
    write_ply(tmp_path / "m.ply", V / 1000, F)
    with caplog.at_level(logging.INFO, logger="toolkit.scan.io"):
        s = read_scan(tmp_path / "mm.ply")
    assert s.units == "mm" and "inferred 'mm'" in caplog.text and "mm.ply" in caplog.text
    assert np.allclose(s.points, V / 1000)
    assert read_scan(tmp_path / "m.ply").units == "m"


@pytest.mark.parametrize("scale", [1e-5, 0.1, 10.0, 1e5])
def test_implausible_size_is_an_error(tmp_path, scale, ellipsoid):
    V, F = ellipsoid()
    path = tmp_path / "odd.ply"
    write_ply(path, V * scale, F)
    with pytest.raises(UnderclothError, match="cannot infer units") as err:
        read_scan(path)
    assert str(path) in str(err.value)


def test_explicit_wrong_units_is_an_error(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(40, 60)
    path = tmp_path / "p.ply"
    write_ply(path, V, F)
    with pytest.raises(UnderclothError, match="fits units 'mm'"):
        read_scan(path, units="m")
    with pytest.raises(UnderclothError, match="unknown units"):
        read_scan(path, units="furlong")


def test_all_nan_scan_is_an_error(tmp_path):
    path = tmp_path / "nan.ply"
    write_ply(path, np.full((10, 3), np.nan))
    with pytest.raises(UnderclothError, match="no finite points"):
        read_scan(path)


def test_mesh_normals_outward_even_with_inverted_winding(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(40, 60)
    for faces in (F, F[:, ::-1]):
        write_ply(tmp_path / "w.ply", V, faces)
        s = read_scan(tmp_path / "w.ply")
        centre = s.points.mean(0)
        assert (np.einsum("ij,ij->i", s.normals, s.points - centre) > 0).all()


def test_open_fragment_normals_face_away_from_body(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(40, 60)
    y, z = np.meshgrid(np.linspace(850, 950, 6), np.linspace(-50, 50, 6), indexing="ij")
    patch = np.column_stack([np.full(36, 450.0), y.ravel(), z.ravel()])
    idx = np.arange(36).reshape(6, 6)
    pf = np.vstack([np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:]], -1).reshape(-1, 3),
                    np.stack([idx[:-1, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 3)]) + len(V)
    for faces in (np.vstack([F, pf]), np.vstack([F, pf])[:, ::-1]):
        write_ply(tmp_path / "frag.ply", np.vstack([V, patch]), faces)
        s = read_scan(tmp_path / "frag.ply")
        assert np.allclose(s.normals[len(V):], [1, 0, 0])
        assert (np.einsum("ij,ij->i", s.normals[:len(V)], s.points[:len(V)] - [0, 0.9, 0]) > 0).all()


def test_file_normals_used_and_oriented(tmp_path, person_mesh_mm, person_cloud):
    from toolkit.geometry import vertex_normals

    V, F = person_mesh_mm(40, 60)
    rng = np.random.default_rng(0)
    n = vertex_normals(V, F) + rng.normal(scale=0.2, size=V.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for sign in (1, -1):
        write_ply(tmp_path / "n.ply", V, F, normals=sign * n * rng.uniform(0.5, 2, (len(n), 1)))
        assert np.allclose(read_scan(tmp_path / "n.ply").normals, n)
    P, N = person_cloud(8000)
    write_ply(tmp_path / "pc.ply", P, normals=-N * rng.uniform(0.5, 2, (len(N), 1)))
    assert np.allclose(read_scan(tmp_path / "pc.ply").normals, N)


def test_point_cloud_normals_estimated_outward(person_cloud):
    P, N = person_cloud()
    est = estimate_point_normals(P)
    agree = np.einsum("ij,ij->i", est, N)
    assert np.allclose(np.linalg.norm(est, axis=1), 1)
    assert np.median(np.abs(agree)) > 0.99
    assert (agree > 0).mean() > 0.98


def _scan_from_mesh(V, F, **kw):
    from toolkit.geometry import vertex_normals

    return Scan(points=V, faces=F, normals=vertex_normals(V, F), path="test.ply", **kw)


def test_clean_counts_each_problem(ellipsoid):
    V, F = ellipsoid(30, 40)
    V = V + [0, 0.9, 0]
    n = len(V)
    debris_V = np.array([[1.0, 1, 1], [1.01, 1, 1], [1.0, 1.01, 1]])
    V2 = np.vstack([V, V[:5], [[np.nan, 0, 0]], [[0.0, 0.9, 0]], debris_V, [[5e3, 5, 5]]])
    F2 = np.vstack([
        F,
        [[n, n + 1, 2]],              # uses duplicates of 0,1 -> repeats face (0,1,2) after merging
        [[0, 0, 1]],                  # repeated index
        [[0, 1, n + 5]],              # touches the NaN point
        [[n + 7, n + 8, n + 9]],      # floating debris triangle
        [[3, 4, 3]],
    ])
    colors = np.random.default_rng(0).uniform(size=(len(V2), 3))
    scan = _scan_from_mesh(V2, F2, colors=colors)
    out, counts = clean_scan(scan, dict(cleaning_settings(), min_component_fraction=0.01))
    assert counts["nonfinite_points"] == 1 and counts["far_outliers"] == 1
    assert counts["duplicate_vertices"] == 5
    assert counts["degenerate_faces"] == 2
    assert counts["duplicate_faces"] == 1
    assert counts["unreferenced_vertices"] == 1
    assert counts["debris_components"] == 1 and counts["debris_points"] == 3
    assert out.n_points == n and len(out.faces) == len(F)
    assert np.array_equal(out.source_index, np.arange(n))
    assert np.allclose(out.points, V) and np.allclose(out.colors, colors[:n])
    assert np.array_equal(np.sort(np.sort(out.faces, 1), 0), np.sort(np.sort(F, 1), 0))


def test_clean_point_cloud_removes_far_outliers(person_cloud):
    P, N = person_cloud(20000)
    rng = np.random.default_rng(3)
    far = rng.uniform(-3, 3, size=(200, 3)) + [0, 5, 0]
    scan = Scan(points=np.vstack([P, far]), faces=None, normals=np.vstack([N, N[:200]]))
    out, counts = clean_scan(scan)
    assert counts["far_outliers"] + counts["debris_points"] >= 195
    assert out.n_points >= len(P) - 50
    assert (out.source_index < len(P)).sum() >= len(P) - 50


def test_clean_leaves_nothing_is_an_error():
    scan = Scan(points=np.full((4, 3), np.nan), faces=None, normals=np.zeros((4, 3)), path="x.ply")
    with pytest.raises(UnderclothError, match="x.ply: nothing is left"):
        clean_scan(scan)


def test_source_index_follows_labels(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(40, 60)
    labels = np.arange(len(V)) % 4
    V = V.copy()
    V[7] = np.nan
    write_ply(tmp_path / "s.ply", V, F)
    scan, _ = clean_scan(read_scan(tmp_path / "s.ply"))
    sub = downsample(scan, n=500)
    assert 7 not in scan.source_index
    assert np.array_equal(labels[sub.source_index], sub.source_index % 4)
    assert np.allclose(sub.points, V[sub.source_index] / 1000)


def test_downsample_n_and_voxel(person_cloud):
    P, N = person_cloud(30000)
    scan = Scan(points=P, faces=None, normals=N)
    a = downsample(scan, n=1000)
    assert a.n_points == 1000 and a.faces is None
    assert np.array_equal(a.source_index, downsample(scan, n=1000).source_index)
    assert downsample(scan, n=10 ** 6).n_points == scan.n_points
    v = downsample(scan, voxel=0.03)
    cells = np.floor(v.points / 0.03).astype(int)
    assert len(np.unique(cells, axis=0)) == v.n_points
    assert len(np.unique(np.floor(P / 0.03).astype(int), axis=0)) == v.n_points
    with pytest.raises(ValueError):
        downsample(scan)


def _reference_unique_rows(a):
    """First occurrences sorted by position and the inverse, from np.unique."""
    _, first, inverse = np.unique(a, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    return first[order], position[inverse.ravel()]


def test_unique_rows_matches_np_unique_with_and_without_hash_collisions():
    from toolkit.scan.clean import _HASH_MULTIPLIERS, unique_rows, unique_rows_exact

    rng = np.random.default_rng(5)
    a = rng.integers(-2_000_000, 2_000_000, size=(20_000, 3))
    a[rng.choice(len(a), 300)] = a[rng.choice(len(a), 300)]
    for f in (unique_rows, unique_rows_exact):
        first, inverse = f(a)
        ref_first, ref_inverse = _reference_unique_rows(a)
        assert np.array_equal(first, ref_first) and np.array_equal(inverse, ref_inverse)
        assert np.array_equal(a[first][inverse], a)
    # two different rows with one hash: (x1 m0) ^ y1 == (x2 m0) ^ y2
    m0 = _HASH_MULTIPLIERS[0]
    x1, y1, x2 = np.uint64(12345), np.uint64(678), np.uint64(999)
    with np.errstate(over="ignore"):
        y2 = (x1 * m0) ^ y1 ^ (x2 * m0)
    b = np.array([[x1, y1], [x2, y2], [x1, y1]], dtype=np.uint64).view(np.int64)
    first, inverse = unique_rows(b)
    assert first.tolist() == [0, 1] and inverse.tolist() == [0, 1, 0]
    assert unique_rows(np.zeros((0, 3), np.int64))[0].shape == (0,)
