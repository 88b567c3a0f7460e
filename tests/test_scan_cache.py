"""The cleaned-scan cache: the same scan as cleaning it again, read back when valid, redone when the source,
the cleaning settings or the units change."""

import os

import numpy as np

from toolkit.scan import read_clean_scan, write_ply
from toolkit.scan.cache import cached_clean_scan
from toolkit.specs import load_spec

SETTINGS = load_spec("buff")["cleaning"]


def _same(a, b):
    assert np.array_equal(a.points, b.points) and np.array_equal(a.normals, b.normals)
    assert (a.faces is None) == (b.faces is None) and (a.faces is None or np.array_equal(a.faces, b.faces))
    assert (a.colors is None) == (b.colors is None) and (a.colors is None or np.array_equal(a.colors, b.colors))
    assert np.array_equal(a.source_index, b.source_index) and a.cleaning == b.cleaning
    assert (a.path, a.units) == (b.path, b.units)


def test_cached_scan_equals_a_fresh_cleaning(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(30, 40)
    V = np.vstack([V, V[:5]])  # duplicates that cleaning merges
    colors = np.random.default_rng(0).integers(0, 255, (len(V), 3)).astype(np.uint8)
    src, cache = tmp_path / "s.000001.ply", tmp_path / "scans" / "s.000001.npz"
    write_ply(src, V, F, colors=colors)
    fresh = read_clean_scan(src, "mm", SETTINGS)[0]
    first = cached_clean_scan(src, cache, "mm", SETTINGS)
    assert cache.is_file() and fresh.cleaning["duplicate_vertices"] == 5
    _same(first, fresh)
    stamp = cache.stat().st_mtime_ns
    again = cached_clean_scan(src, cache, "mm", SETTINGS)
    _same(again, fresh)
    assert cache.stat().st_mtime_ns == stamp  # read back, not cleaned again


def test_cache_is_redone_when_source_settings_or_units_change(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(20, 30)
    src, cache = tmp_path / "s.000002.ply", tmp_path / "s.000002.npz"
    write_ply(src, V, F)
    cached_clean_scan(src, cache, "mm", SETTINGS)
    write_ply(src, V[:, [0, 1, 2]] + [0.0, 10.0, 0.0], F)
    os.utime(src, ns=(1, 1))
    moved = cached_clean_scan(src, cache, "mm", SETTINGS)
    assert np.allclose(moved.points[:, 1], (V[moved.source_index, 1] + 10.0) * 1e-3)
    few = cached_clean_scan(src, cache, "mm", dict(SETTINGS, max_points=100))
    assert few.n_points == 100
    cm = cached_clean_scan(src, cache, "cm", dict(SETTINGS, max_points=100))
    assert np.allclose(cm.points, few.points * 10.0)
