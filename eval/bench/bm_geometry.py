"""Benchmark of the geometry queries and scan I/O (medians, ms).

    python -m eval.bench.bm_geometry [--repeats 7] [--model neutral]

Closest points: 100k queries within 5 cm of the ~7k-vertex body mesh, and the
body vertices against a ~100k-vertex scan mesh. KD-trees over the 100k scan
points, queried with 100k points within ~5 mm of them and with the body
vertices: scipy cKDTree, Open3D's NearestNeighborSearch (what `PointIndex`
uses) and `PointIndex` itself. Also vertex normals, the heat-method geodesic
field and reading/cleaning a 100k-vertex PLY.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _median_ms(fn, repeats: int) -> float:
    """Median wall time of fn() in milliseconds over `repeats` runs (after one warm-up)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _sphere_mesh(n_vertices: int, radii=(0.18, 0.85, 0.14)) -> tuple[np.ndarray, np.ndarray]:
    """A person-sized ellipsoid mesh (V (N, 3) metres, F (F, 3)) with about n_vertices vertices."""
    import open3d as o3d

    resolution = max(4, int(round(np.sqrt(n_vertices / 2))))
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=resolution)
    return np.asarray(m.vertices) * radii, np.asarray(m.triangles).astype(np.int64)


def _body_mesh(name: str) -> tuple[np.ndarray, np.ndarray, str]:
    """The shipped body model's template, or a 7k-vertex ellipsoid when models are not available."""
    try:
        from toolkit.body.model import load_model

        model = load_model(name)
        return model.v_template, model.f, f"body model '{name}'"
    except Exception as exc:  # noqa: BLE001 - any failure means: benchmark on a stand-in mesh
        V, F = _sphere_mesh(7000)
        return V, F, f"7k-vertex ellipsoid (model '{name}' not available: {type(exc).__name__})"


def _surface_queries(V, F, n, spread, rng):
    """n points scattered within +-spread of the mesh surface (n, 3)."""
    from toolkit.geometry import vertex_normals

    i = rng.integers(0, len(V), n)
    return V[i] + vertex_normals(V, F)[i] * rng.uniform(-spread, spread, (n, 1))


def main(argv: list[str] | None = None) -> int:
    import open3d as o3d
    from scipy.spatial import cKDTree

    from toolkit.geometry import GeodesicField, MeshQuery, PointIndex, vertex_normals
    from toolkit.scan import clean_scan, read_scan, write_ply

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="neutral", help="shipped model name or model file")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    r = args.repeats
    rng = np.random.default_rng(0)
    V, F, what = _body_mesh(args.model)
    SV, SF = _sphere_mesh(100_000, radii=(0.2, 0.87, 0.16))
    SV = SV + rng.normal(scale=0.001, size=SV.shape)
    q100k = _surface_queries(V, F, 100_000, 0.05, rng)
    print(f"body mesh: {what}, {len(V)} vertices, {len(F)} faces; scan mesh {len(SV)} vertices, {len(SF)} faces")
    print(f"(medians of {r} runs after a warm-up; the 2-core machine may be shared)")

    body = MeshQuery(V, F)
    scan = MeshQuery(SV, SF)
    rows = [
        ("MeshQuery build, body mesh", lambda: MeshQuery(V, F)),
        ("closest: 100k points -> body mesh", lambda: body.closest(q100k)),
        ("MeshQuery build, 100k scan mesh", lambda: MeshQuery(SV, SF)),
        ("closest: body vertices -> scan mesh", lambda: scan.closest(V)),
        ("vertex_normals, 100k scan mesh", lambda: vertex_normals(SV, SF)),
    ]
    P = SV
    tree = cKDTree(P)
    idx = PointIndex(P)
    p32 = o3d.core.Tensor(P.astype(np.float32))
    nns = o3d.core.nns.NearestNeighborSearch(p32)
    nns.knn_index()
    near = SV[rng.integers(0, len(SV), 100_000)] + rng.normal(scale=0.005, size=(100_000, 3))
    q32 = o3d.core.Tensor(near.astype(np.float32))

    def o3d_build():
        n = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(P.astype(np.float32)))
        n.knn_index()

    rows += [
        ("kd build, 100k points: scipy cKDTree", lambda: cKDTree(P)),
        ("kd build, 100k points: open3d nns", o3d_build),
        ("kd build, 100k points: PointIndex", lambda: PointIndex(P)),
        ("kd k=1, 100k queries: scipy cKDTree", lambda: tree.query(near, workers=-1)),
        ("kd k=1, 100k queries: open3d nns", lambda: nns.knn_search(q32, 1)),
        ("kd k=1, 100k queries: PointIndex", lambda: idx.nearest(near)),
        ("kd k=8, 100k queries: scipy cKDTree", lambda: tree.query(near, k=8, workers=-1)),
        ("kd k=8, 100k queries: open3d nns", lambda: nns.knn_search(q32, 8)),
        ("kd k=8, 100k queries: PointIndex", lambda: idx.nearest(near, k=8)),
        ("kd k=1, body vertices: scipy cKDTree", lambda: tree.query(V, workers=-1)),
        ("kd k=1, body vertices: PointIndex", lambda: idx.nearest(V)),
    ]
    src = np.zeros(len(V), bool)
    src[rng.choice(len(V), 200, replace=False)] = True
    geo = GeodesicField(V, F)
    rows += [
        ("GeodesicField build, body mesh", lambda: GeodesicField(V, F)),
        ("GeodesicField distance, 200 sources", lambda: geo.distance(src)),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scan.ply"
        write_ply(path, (SV * 1000).astype(np.float32), SF, colors=rng.uniform(size=SV.shape))
        pc = Path(tmp) / "cloud.ply"
        write_ply(pc, (SV * 1000).astype(np.float32))
        s = read_scan(path, units="mm")
        rows += [
            ("read_scan, 100k-vertex binary PLY mesh", lambda: read_scan(path, units="mm")),
            ("read_scan, 100k-point cloud (normals estimated)", lambda: read_scan(pc, units="mm")),
            ("clean_scan, 100k-vertex mesh", lambda: clean_scan(s)),
        ]
        for name, fn in rows:
            print(f"{name:48s} median {_median_ms(fn, r):8.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
