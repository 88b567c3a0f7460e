"""Pose-stress benchmark: every frame of a pose library fitted from a cold start (success, mm, seconds).

    python -m eval.bench.bm_pose --cold [--data DIR] [--garments CODE ...] [--frames a:b:step] [--workers 2]
        [--model NAME] [--spec KIND|YAML] [--out results.json]

The data is a dataset in the project's layout, by default the pose library of `undercloth synth`
(generated into `--data` when it holds no dataset: every pose family of toolkit.synth.poses, naked
(`minimal`) and in t-shirt and long pants (`shortlong`), a different pose every frame):

    undercloth synth --out DIR --garments minimal shortlong --actions t_pose arms_v ... random --frames 20

`--cold` fits every selected frame on its own, with no previous frame and no given joints (the
automatic initialisation; the only mode). Naked scans are fitted as all skin, clothed ones with
their ground-truth skin/cloth labels (the objective the method fits once segmented). A frame's error
is the mean distance from the ground-truth body's vertices to the fitted body (mm); it succeeds
below `--success-mm` (5). Printed per garment and pose family: frames, success rate, mean, median and
95th percentile error, median wall and CPU seconds per cold start (the whole registration fit). Frames run
in `--workers` processes (one BLAS thread each), so with 2 workers on 2 cores a frame's wall time
is that of a loaded core.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

NAKED = "minimal"
CLOTHED = "shortlong"


def ensure_library(root: Path, frames: int, resolution: int) -> Path:
    """The dataset at root, generated (the pose library, naked and clothed, seed 0) when absent."""
    if (root / "dataset.json").is_file():
        return root
    from toolkit.synth import SynthConfig, generate
    from toolkit.synth.poses import FAMILIES

    print(f"generating the pose library ({frames} frames a family) in {root} ...", flush=True)
    generate(SynthConfig(out=root, kind="buff", garments=[NAKED, CLOTHED], actions=list(FAMILIES), frames=frames,
                         resolution=resolution, seed=0))
    return root


def cold_fit(root: str, subject: str, sequence: str, frame: int, model_name: str | None, spec_name: str) -> dict:
    """Fit one frame from a cold start: its error (mm), energy (without the reverse term:
    toolkit.fit.objective.comparable_fit_energy), wall and CPU seconds, init seconds."""
    from eval.bench.bm_fit import point_distances
    from toolkit.body.model import load_model
    from toolkit.datasets import Dataset
    from toolkit.fit.objective import comparable_fit_energy
    from toolkit.fit.stages import register_frame
    from toolkit.specs import load_spec

    data = Dataset(root)
    seq = data.sequence(subject, sequence)
    model = _model(model_name or data.model_name(subject))
    spec = load_spec(spec_name)
    scan = seq.load_scan(frame, clean=True)
    labels = None
    if seq.garment != NAKED:
        labels = seq.gt_labels(frame)
        labels = None if labels is None else labels[scan.source_index]
    t0, c0 = time.perf_counter(), time.process_time()
    fit = register_frame(scan, model, spec["weights"], spec["solver"], labels)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    gt_V, _ = seq.gt_body(frame)
    err = 1e3 * float(point_distances(gt_V, fit.vertices, model.f).mean())
    return {"subject": subject, "garment": seq.garment, "family": seq.action, "frame": frame, "error_mm": err,
            "energy": comparable_fit_energy(fit), "wall_s": wall, "cpu_s": cpu, "init_s": fit.timings.get("init", float("nan")),
            "points": scan.n_points}


_MODELS: dict = {}


def _model(name: str):
    from toolkit.body.model import load_model

    if name not in _MODELS:
        _MODELS[name] = load_model(name)
    return _MODELS[name]


def _warm_up() -> None:
    """Worker start: one BLAS thread, Open3D imported."""
    from threadpoolctl import threadpool_limits

    from toolkit.geometry import PointIndex

    threadpool_limits(limits=1, user_api="blas")
    PointIndex(np.zeros((4, 3)))


def table(rows: list[dict], success_mm: float) -> str:
    """Markdown table per garment and family (and each garment's total): frames, success, mean, median, p95
    error (mm), median wall and CPU seconds per cold start."""
    lines = ["| garment | pose family | frames | success | mean mm | median mm | p95 mm | s / cold start (CPU) |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for garment in sorted({r["garment"] for r in rows}):
        g_rows = [r for r in rows if r["garment"] == garment]
        families = list(dict.fromkeys(r["family"] for r in g_rows))
        for name, sel in [(f, [r for r in g_rows if r["family"] == f]) for f in families] + [("**all**", g_rows)]:
            e = np.array([r["error_mm"] for r in sel])
            lines.append(f"| {garment} | {name} | {len(sel)} | {100 * np.mean(e < success_mm):.1f}% | {e.mean():.2f} | "
                         f"{np.median(e):.2f} | {np.percentile(e, 95):.2f} | "
                         f"{np.median([r['wall_s'] for r in sel]):.2f} ({np.median([r['cpu_s'] for r in sel]):.2f}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cold", action="store_true", required=True, help="fit every frame from a cold start")
    parser.add_argument("--data", default="out/bench_pose/data", help="dataset root (generated when absent)")
    parser.add_argument("--garments", nargs="+", help="only the sequences of these garment codes (default all)")
    parser.add_argument("--frames", default="0:", help="python slice over each sequence's frames (default all)")
    parser.add_argument("--library-frames", type=int, default=20, help="frames per family when generating")
    parser.add_argument("--resolution", type=int, default=100_000, help="scan vertices when generating")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--model", default=None, help="body model (default: by the subject's gender)")
    parser.add_argument("--spec", default="buff", help="data spec giving weights and solver settings")
    parser.add_argument("--success-mm", type=float, default=5.0)
    parser.add_argument("--out", default=None, help="also write every frame's figures to this JSON file")
    args = parser.parse_args(argv)
    from toolkit.datasets import Dataset
    from toolkit.pipeline import select_frames

    root = ensure_library(Path(args.data), args.library_frames, args.resolution)
    data = Dataset(root)
    jobs = [(str(root), seq.subject, seq.name, f, args.model, args.spec)
            for seq in data.sequences() if not args.garments or seq.garment in args.garments
            for f in select_frames(seq.frames, args.frames)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn"), initializer=_warm_up) as pool:
        rows = []
        for r in pool.map(cold_fit, *zip(*jobs)):
            rows.append(r)
            print(f"{r['garment']}_{r['family']} {r['frame']:06d}: {r['error_mm']:7.2f} mm  E {r['energy']:.3f}  {r['wall_s']:5.2f} s "
                  f"({r['cpu_s']:5.2f} s CPU, init {r['init_s']:.2f} s)", flush=True)
    print(f"{len(rows)} cold starts in {time.perf_counter() - t0:.0f} s, {args.workers} workers, data {root}, "
          f"{np.mean([r['points'] for r in rows]):.0f} scan points on average")
    print(table(rows, args.success_mm))
    if args.out:
        from toolkit.io_atomic import write_json

        write_json(Path(args.out), {"rows": rows, "success_mm": args.success_mm, "frames": args.frames})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
