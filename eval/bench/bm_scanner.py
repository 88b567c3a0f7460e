"""Benchmark of real-scanner input: point clouds, clutter, far outliers, huge point counts (mm, seconds).

    python -m eval.bench.bm_scanner [--data DIR] [--sequence S] [--frames 0:60:20] [--points 1000000]
        [--out DIR] [--variants mesh cloud ...]

Each selected frame of a synthetic sequence (generated into `--data` when it
holds no dataset) is rewritten as inputs the generator does not make, in the
file's units: `mesh` (the scan as it is), `cloud` (vertices only, no colour,
normals estimated), `cluttered` (the cloud tilted 6 degrees and moved off the
origin, standing on a turntable over a floor, with stray points, debris
clusters and holes), `outlier_mesh` (one vertex at 1e20), `outliers_cloud`
(the cloud with ten points at 1e15), `dense` (`--points` noisy points resampled
from the mesh). Each is read (units inferred), cleaned and fitted from a cold
start as the registration stage does; figures per variant, medians over the
frames: mean ground-truth-to-estimate error (mm), the clean scan's
distance to the fit (mm), and seconds for read + clean and for the fit.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

VARIANTS = ("mesh", "cloud", "cluttered", "outlier_mesh", "outliers_cloud", "dense")


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by angle (rad) about a unit axis (3,) (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def disc_points(centre: np.ndarray, normal: np.ndarray, radius: float, n: int, rng: np.random.Generator,
                noise: float) -> np.ndarray:
    """n points (n, 3) uniform on a disc (centre (3,), unit normal (3,)) with Gaussian noise along the normal."""
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    r, a = radius * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    return (centre + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v
            + rng.normal(scale=noise, size=(n, 1)) * normal)


def turntable_points(centre: np.ndarray, radius: float, height: float, n: int, rng: np.random.Generator,
                     noise: float) -> np.ndarray:
    """n points (n, 3) on a y-up turntable whose top disc is centred at centre (3,): the top and the side."""
    n_top = int(n * radius / (radius + 2 * height))
    top = disc_points(centre, np.array([0, 1.0, 0]), radius, n_top, rng, noise)
    a = rng.uniform(0, 2 * np.pi, n - n_top)
    side = np.column_stack([radius * np.cos(a), -height * rng.random(n - n_top), radius * np.sin(a)])
    side[:, [0, 2]] += rng.normal(scale=noise, size=(len(side), 1)) * side[:, [0, 2]] / radius
    return np.vstack([top, centre + side])


def clutter(points: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
    """The cloud points (P, 3) (file units, `scale` metres per unit, y up, feet on y = min) with 10 holes,
    a 0.45 m turntable 8 cm high under the feet on a 1.3 m floor disc, 300 stray points, 6 debris
    clusters, then tilted 6 degrees and moved 0.4 m off the origin: the scene (P', 3) in file units,
    the rotation (3, 3) and pivot (3,) metres, and the number of person points (the scene's first)."""
    m = points * scale
    centres = m[rng.choice(len(m), 10, replace=False)]
    d = np.linalg.norm(m[:, None] - centres[None], axis=2)
    m = m[(d > rng.uniform(0.02, 0.05, 10)).all(axis=1)]
    foot = np.array([np.median(m[:, 0]), m[:, 1].min() - 0.002, np.median(m[:, 2])])
    n = len(m)
    table = turntable_points(foot, 0.45, 0.08, n // 6, rng, 0.001)
    floor = disc_points(foot - [0, 0.08, 0], np.array([0, 1.0, 0]), 1.3, n // 4, rng, 0.001)
    lo, hi = m.min(0) - 0.5, m.max(0) + 0.5
    stray = rng.uniform(lo, hi, size=(300, 3))
    debris = (rng.uniform(lo, hi, size=(6, 1, 3)) + rng.normal(scale=0.01, size=(6, 40, 3))).reshape(-1, 3)
    scene = np.vstack([m, table, floor, stray, debris])
    R = _rotation(np.array([1.0, 0, 0.5]) / np.sqrt(1.25), np.radians(6))
    return ((scene - foot) @ R.T + foot + [0.4, -0.3, 0.2]) / scale, R, foot, len(m)


def make_variants(V: np.ndarray, F: np.ndarray, colors, scale: float, n_dense: int, seed: int) -> dict:
    """variant name -> (points (P, 3), faces or None, colors or None, rigid (R (3, 3), pivot (3,), shift (3,))
    metres applied to the scene, or None)."""
    from eval.bench.bm_fit import sample_surface

    rng = np.random.default_rng(seed)
    out = {"mesh": (V, F, colors, None), "cloud": (V, None, None, None)}
    pts, R, pivot, _ = clutter(V, rng, scale)
    out["cluttered"] = (pts, None, None, (R, pivot, np.array([0.4, -0.3, 0.2])))
    bad = V.copy()
    bad[rng.integers(len(V))] = 1e20
    out["outlier_mesh"] = (bad, F, colors, None)
    out["outliers_cloud"] = (np.vstack([V, rng.choice([-1, 1], (10, 3)) * 1e15]), None, None, None)
    from toolkit.geometry import face_normals

    dense, face, _ = sample_surface(V, F, n_dense, rng)
    dense += rng.normal(scale=0.001 / scale, size=(n_dense, 1)) * face_normals(V, F)[face]
    out["dense"] = (dense, None, None, None)
    return out


def fit_variant(path: Path, model, spec: dict, body: np.ndarray, clean_points: np.ndarray, rigid) -> dict:
    """Read, clean and cold-fit one variant file; errors (mm) against the ground-truth body (N, 3) and
    the clean scan's points (P, 3), both moved by `rigid` when the variant was."""
    from eval.bench.bm_fit import point_distances
    from toolkit.fit.stages import register_frame
    from toolkit.scan import read_clean_scan

    t0 = time.perf_counter()
    scan, counts = read_clean_scan(path, None, spec["cleaning"])
    t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = register_frame(scan, model, spec["weights"], spec["solver"])
    t_fit = time.perf_counter() - t0
    if rigid is not None:
        R, pivot, shift = rigid
        body = (body - pivot) @ R.T + pivot + shift
        clean_points = (clean_points - pivot) @ R.T + pivot + shift
    return {"gt_mm": 1e3 * float(point_distances(body, fit.vertices, model.f).mean()),
            "scan_mm": 1e3 * float(point_distances(clean_points, fit.vertices, model.f).mean()),
            "read_s": t_read, "fit_s": t_fit, "points": scan.n_points,
            "removed": {k: v for k, v in counts.items() if v}}


def main(argv: list[str] | None = None) -> int:
    from eval.bench.bm_register import ensure_data
    from toolkit.datasets import Dataset
    from toolkit.pipeline import select_frames
    from toolkit.tasks import cached_model
    from toolkit.scan import read_mesh, read_ply, write_ply

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="out/bench_scanner/data", help="dataset root (generated when absent)")
    parser.add_argument("--sequence", default=None, help="<garment>_<action> (default: the first)")
    parser.add_argument("--frames", default="0:60:20", help="a:b:step over the frame list (default 0:60:20)")
    parser.add_argument("--points", type=int, default=1_000_000, help="points of the dense variant")
    parser.add_argument("--out", default="out/bench_scanner/inputs", help="where the variant files go")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    args = parser.parse_args(argv)

    ds = Dataset(ensure_data(Path(args.data)))
    seq = next((s for s in ds.sequences() if args.sequence in (None, s.name)), None)
    if seq is None:
        raise SystemExit(f"{args.data}: no sequence {args.sequence}")
    model, spec, scale = cached_model(ds.model_name(seq.subject)), ds.spec, ds.scale
    rows = {v: [] for v in args.variants}
    for frame in select_frames(seq.frames, args.frames):
        V, F = read_mesh(seq.scan_path(frame))
        ply = read_ply(seq.scan_path(frame))
        colors = np.column_stack([ply.vertex[c] for c in ("red", "green", "blue")]) if "red" in ply.vertex else None
        body = seq.gt_body(frame)[0]
        clean = V * scale
        for name, (pts, faces, col, rigid) in make_variants(V, F, colors, scale, args.points, frame).items():
            if name not in rows:
                continue
            path = Path(args.out) / f"{name}.{frame:06d}.ply"
            write_ply(path, pts, faces, colors=col)
            r = fit_variant(path, model, spec, body, clean, rigid)
            rows[name].append(r)
            print(f"frame {frame:06d} {name:15s} {r['points']:8d} points  GT {r['gt_mm']:6.2f} mm  scan "
                  f"{r['scan_mm']:6.2f} mm  read+clean {r['read_s']:6.2f} s  fit {r['fit_s']:6.2f} s  "
                  f"removed {r['removed']}", flush=True)
    print(f"{seq.subject}/{seq.name}, frames {args.frames}, medians:")
    print("| input | points fitted | GT error mm | clean scan to fit mm | read + clean s | fit s |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, rs in rows.items():
        med = {k: np.median([r[k] for r in rs]) for k in ("points", "gt_mm", "scan_mm", "read_s", "fit_s")}
        print(f"| {name} | {med['points']:.0f} | {med['gt_mm']:.2f} | {med['scan_mm']:.2f} | {med['read_s']:.2f} "
              f"| {med['fit_s']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
