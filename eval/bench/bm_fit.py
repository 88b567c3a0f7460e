"""Benchmark and accuracy check of the single-frame fit on synthetic frames (medians, mm, seconds).

    python -m eval.bench.bm_fit [--model neutral] [--frames 5] [--points 100000] [--cases naked,register,clothed]
        [--spec buff|YAML] [--profile out.html]

Frames are made from the model itself: a random shape and pose, the posed body
sampled at `--points` surface points (naked), or the same body under a smooth
"clothing" layer offset along the normals (thin at the skin boundary, up to
about 2 cm far from it) with per-point labels. Errors: mean distance from the
ground-truth body's vertices to the estimated surface (body error), and from
the scan points to the fitted surface (registration).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from toolkit.body.lbs import pose_body
from toolkit.body.model import BodyModel
from toolkit.scan import Scan

UPPER = ("spine1", "spine2", "spine3", "left_collar", "right_collar", "left_shoulder", "right_shoulder")
LOWER = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee")


@dataclass
class SyntheticFrame:
    """A synthetic scan with its ground truth: scan (Scan, metres), labels (P,) (0 skin, 1 upper, 2 lower),
    body (N, 3) posed naked ground-truth vertices, pose (J, 3), trans (3,), beta (B,)."""

    scan: Scan
    labels: np.ndarray
    body: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    beta: np.ndarray


def sample_surface(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator):
    """n area-weighted random points on a mesh: points (n, 3), face (n,), bary (n, 3)."""
    from toolkit.geometry import face_normals

    area = 0.5 * np.linalg.norm(face_normals(V, F, unit=False), axis=1)
    face = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.column_stack([1 - u - v, u, v])
    return np.einsum("pk,pkc->pc", bary, V[F[face]]), face, bary


def cloth_thickness(model: BodyModel, max_mm: float = 20.0, min_mm: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex garment label (N,) (0 skin, 1 upper, 2 lower) and thickness (N,) metres that grows
    from min_mm at the skin boundary to about max_mm 15 cm away (geodesically)."""
    from toolkit.geometry import GeodesicField

    names = np.array(model.joint_names)[np.argmax(model.weights, axis=1)]
    label = np.where(np.isin(names, UPPER), 1, np.where(np.isin(names, LOWER), 2, 0))
    d = GeodesicField(model.v_template, model.f).distance(label == 0)
    d = np.where(np.isfinite(d), d, 0.0)
    t = (min_mm + (max_mm - min_mm) * (1 - np.exp(-d / 0.07))) * 1e-3
    return label, np.where(label > 0, t, 0.0)


def synthetic_frame(model: BodyModel, rng: np.random.Generator, n_points: int = 100_000, clothed: bool = False,
                    pose_scale: float = 0.15, yaw: float | None = None, holes: float = 0.0,
                    outliers: float = 0.0, noise_m: float = 0.0) -> SyntheticFrame:
    """A random frame: shape beta ~ 0.8 N(0, I), pose ~ N(0, pose_scale^2) per joint (arms lowered a little),
    root yaw (random when None); optional clothing, holes (fraction of points removed in 12 patches),
    far outliers (fraction of extra points 0.3-1 m away) and Gaussian noise."""
    from toolkit.geometry import face_normals, vertex_normals

    beta = 0.8 * rng.normal(size=model.n_betas)
    pose = rng.normal(size=(model.n_joints, 3)) * pose_scale
    pose[0] = [0.0, rng.uniform(-np.pi, np.pi) if yaw is None else yaw, 0.0]
    for name, sign in (("left_shoulder", -1), ("right_shoulder", 1)):
        if name in model.joint_names:
            pose[model.joint_names.index(name), 2] += sign * 0.4
    trans = np.array([rng.uniform(-0.5, 0.5), 0.0, rng.uniform(-0.5, 0.5)])
    body = pose_body(model, pose, trans, beta).vertices
    vlabel = np.zeros(model.n_vertices, dtype=np.int64)
    outer = body
    if clothed:
        vlabel, thick = cloth_thickness(model)
        outer = body + vertex_normals(body, model.f) * thick[:, None]
    pts, face, bary = sample_surface(outer, model.f, n_points, rng)
    normals = face_normals(outer, model.f)[face]
    corner_labels = vlabel[model.f[face]]
    labels = corner_labels[np.arange(n_points), np.argmax(bary, axis=1)]
    keep = np.ones(n_points, dtype=bool)
    if holes > 0:
        centres = pts[rng.choice(n_points, 12, replace=False)]
        d = np.min(np.linalg.norm(pts[:, None] - centres[None], axis=2), axis=1)
        keep = d > np.quantile(d, holes)
    pts, normals, labels = pts[keep], normals[keep], labels[keep]
    if noise_m > 0:
        pts = pts + rng.normal(size=pts.shape) * noise_m
    if outliers > 0:
        k = int(outliers * len(pts))
        dirs = rng.normal(size=(k, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        far = pts[rng.choice(len(pts), k)] + dirs * rng.uniform(0.3, 1.0, size=(k, 1))
        pts = np.concatenate([pts, far])
        normals = np.concatenate([normals, dirs])
        labels = np.concatenate([labels, np.zeros(k, dtype=np.int64)])
    scan = Scan(points=pts, faces=None, normals=normals, path="synthetic")
    return SyntheticFrame(scan=scan, labels=labels, body=body, pose=pose, trans=trans, beta=beta)


def point_distances(points: np.ndarray, V: np.ndarray, F: np.ndarray, signed: bool = False) -> np.ndarray:
    """(P,) distances from points (P, 3) to the mesh (V, F); signed: negative where a point is outside
    the mesh (on its normals' side), i.e. positive where the mesh is too fat at a ground-truth point."""
    from toolkit.geometry import MeshQuery

    cl = MeshQuery(V, F).closest(points)
    if not signed:
        return cl.dist
    return np.where(np.einsum("ij,ij->i", points - cl.points, cl.normal) > 0, -cl.dist, cl.dist)


def run_case(model: BodyModel, case: str, frame: SyntheticFrame, weights: dict, settings: dict) -> dict:
    """Fit one frame for a case and return its errors (mm) and time (s): naked (naked scan, all skin),
    register (clothed scan, all skin: T_cloth), clothed (ground-truth labels), naive (clothed scan as if
    naked, shape space only), with a data spec's weights and solver settings."""
    from toolkit.fit.stages import register_frame

    labels = frame.labels if case == "clothed" else None
    settings = dict(settings, iterations_free=0) if case == "naive" else settings
    t0, c0 = time.perf_counter(), time.process_time()
    fit = register_frame(frame.scan, model, weights, settings, labels)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    err = point_distances(frame.body, fit.vertices, model.f, signed=True)
    out = {"time_s": dt, "cpu_s": dc, "iterations": fit.iterations,
           "body_mm": 1e3 * float(np.abs(err).mean()), "signed_mm": 1e3 * float(err.mean()),
           "scan_mm": 1e3 * float(point_distances(frame.scan.points, fit.vertices, model.f).mean()),
           "timings": fit.timings}
    return out


def main(argv: list[str] | None = None) -> int:
    from toolkit.body.model import load_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="neutral")
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--cases", default="naked,register,clothed,naive")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--yaw", type=float, default=None, help="root yaw in radians (default random)")
    parser.add_argument("--holes", type=float, default=0.0, help="fraction of points removed in patches")
    parser.add_argument("--outliers", type=float, default=0.0, help="fraction of far outlier points added")
    parser.add_argument("--noise-mm", type=float, default=0.0)
    parser.add_argument("--spec", default="buff", help="data spec (kind or YAML) giving weights and solver settings")
    parser.add_argument("--profile", default=None, help="write a pyinstrument HTML profile of the fits here")
    args = parser.parse_args(argv)
    from toolkit.specs import load_spec

    spec = load_spec(args.spec)
    fit_kw = {"weights": spec["weights"], "settings": spec["solver"]}
    model = load_model(args.model)
    cases = args.cases.split(",")
    warm = synthetic_frame(model, np.random.default_rng(10_000), 5000)
    run_case(model, "naked", warm, **fit_kw)  # first use builds the per-model caches and imports Open3D
    profiler = None
    if args.profile:
        from pyinstrument import Profiler

        profiler = Profiler()
    results = {c: [] for c in cases}
    for i in range(args.frames):
        rng = np.random.default_rng(args.seed + i)
        naked = synthetic_frame(model, rng, args.points, clothed=False, yaw=args.yaw, holes=args.holes,
                                outliers=args.outliers, noise_m=args.noise_mm * 1e-3)
        rng = np.random.default_rng(args.seed + i)
        clothed = synthetic_frame(model, rng, args.points, clothed=True, yaw=args.yaw, holes=args.holes,
                                  outliers=args.outliers, noise_m=args.noise_mm * 1e-3)
        for c in cases:
            frame = naked if c == "naked" else clothed
            if profiler is not None:
                profiler.start()
            r = run_case(model, c, frame, **fit_kw)
            if profiler is not None:
                profiler.stop()
            results[c].append(r)
            print(f"frame {i} {c:9s} body {r['body_mm']:6.2f} mm (signed {r['signed_mm']:+6.2f})  scan->fit {r['scan_mm']:6.2f} mm  "
                  f"{r['time_s']:5.2f} s ({r['cpu_s']:5.2f} s CPU)  {r['iterations']:3d} evaluations  "
                  + " ".join(f"{k} {v:.2f}" for k, v in r["timings"].items()), flush=True)
    print(f"model {args.model} ({model.n_vertices} vertices), {args.points} scan points, {args.frames} frames, "
          f"holes {args.holes}, outliers {args.outliers}, noise {args.noise_mm} mm")
    for c in cases:
        rs = results[c]
        print(f"{c:9s} median body error {np.median([r['body_mm'] for r in rs]):6.2f} mm (mean "
              f"{np.mean([r['body_mm'] for r in rs]):6.2f}), scan-to-fit {np.median([r['scan_mm'] for r in rs]):6.2f} mm, "
              f"median time {np.median([r['time_s'] for r in rs]):5.2f} s per frame "
              f"({np.median([r['cpu_s'] for r in rs]):5.2f} s CPU)")
    if profiler is not None:
        write_profile(profiler, args.profile)
    return 0


def write_profile(profiler, path: str) -> None:
    """Write a pyinstrument profile as HTML to path and print its text tree."""
    from toolkit.io_atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(profiler.output_html())
    print(profiler.output_text(show_all=False, unicode=False, color=False))


if __name__ == "__main__":
    raise SystemExit(main())
