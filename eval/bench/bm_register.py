"""Benchmark of stage 1, the registration, as `undercloth fit` runs it (seconds, mm).

    python -m eval.bench.bm_register [--data DIR] [--sequence S] [--frames 0:60:3] [--workers 2] [--spec YAML]
        [--profile out.html]

On a synthetic BUFF-like sequence (generated into `--data` when it holds no
dataset: 1 s of shortlong_hips at 60 fps, ~100k scan vertices), two figures:

- latency: the selected frames fitted one after the other in this process, each
  warm-started from the previous one (the first cold), wall and CPU seconds per
  frame, and the mean scan-to-fit distance (T_cloth's registration error);
- throughput: the pipeline's registration stage (key frames, then chunks of `--chunk`
  frames in `--workers` processes, quality and re-fits) on the same frames, wall
  seconds over frames.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

SEQUENCE = ("shortlong", "hips")


def ensure_data(root: Path, seconds: float = 1.0) -> Path:
    """The dataset at root, generated (one BUFF-like shortlong_hips sequence, seed 0) when absent."""
    if (root / "dataset.json").is_file():
        return root
    from toolkit.synth import SynthConfig, generate

    print(f"generating a {seconds:g} s {'_'.join(SEQUENCE)} sequence in {root} ...", flush=True)
    generate(SynthConfig(out=root, kind="buff", subjects=1, garments=[SEQUENCE[0]], actions=[SEQUENCE[1]],
                         seconds=seconds, seed=0))
    return root


def latency(seq, frames: list[int], model, spec: dict, profiler=None) -> list[dict]:
    """Fit frames (list of frame numbers) in order, warm-started: per frame wall, CPU and scan-to-fit (mm)."""
    from eval.bench.bm_fit import point_distances
    from toolkit.fit.stages import register_frame

    rows, prev = [], None
    for frame in frames:
        scan = seq.load_scan(frame, clean=True)
        if profiler is not None:
            profiler.start()
        t0, c0 = time.perf_counter(), time.process_time()
        fit = register_frame(scan, model, spec["weights"], spec["solver"], previous=prev)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if profiler is not None:
            profiler.stop()
        s2f = 1e3 * float(point_distances(scan.points, fit.vertices, model.f).mean())
        rows.append({"frame": frame, "wall": wall, "cpu": cpu, "scan_mm": s2f, "cold": prev is None,
                     "evaluations": fit.iterations})
        print(f"frame {frame:06d} {'cold' if prev is None else 'warm'} {wall:5.2f} s ({cpu:5.2f} s CPU) "
              f"scan->fit {s2f:5.2f} mm  {fit.iterations:3d} evaluations  "
              + " ".join(f"{k} {v:.2f}" for k, v in fit.timings.items() if k not in ("total", "cpu")), flush=True)
        prev = fit
    return rows


def throughput(seq, ref, frames: list[int], model_name: str, workers: int, chunk: int) -> float:
    """Wall seconds of the pipeline's registration stage over frames (key frames, chunks, quality and
    re-fits; into a scratch results folder)."""
    from toolkit.results import ResultsLayout
    from toolkit.tracking import register_sequence

    with tempfile.TemporaryDirectory(prefix="bench_register_") as out:
        layout = ResultsLayout.of(out, ref.subject, ref.name)
        t0 = time.perf_counter()
        register_sequence(ref, frames, seq.frames, layout, model_name, chunk, True, True, {"workers": workers})
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    from toolkit.datasets import Dataset, SequenceRef
    from toolkit.pipeline import REGISTRATION_CHUNK, select_frames
    from toolkit.tasks import cached_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="out/bench_register/data",
                        help="dataset root (generated here when it holds no dataset.json)")
    parser.add_argument("--sequence", default=None, help="<garment>_<action> to fit (default: the first)")
    parser.add_argument("--frames", default="0:60:3", help="a:b:step over the frame list (default 0:60:3)")
    parser.add_argument("--workers", type=int, default=2, help="processes of the throughput run (default 2)")
    parser.add_argument("--chunk", type=int, default=REGISTRATION_CHUNK, help="frames per registration task")
    parser.add_argument("--model", default=None, help="body model (default: the subject's gender)")
    parser.add_argument("--spec", default=None, help="data spec kind or YAML instead of the dataset's")
    parser.add_argument("--profile", default=None, help="write a pyinstrument HTML profile of the latency run")
    args = parser.parse_args(argv)

    root = ensure_data(Path(args.data))
    ds = Dataset(root, kind=args.spec)
    seqs = [s for s in ds.sequences() if args.sequence in (None, s.name)]
    if not seqs:
        raise SystemExit(f"{root}: no sequence {args.sequence}")
    seq = seqs[0]
    spec = ds.spec
    model_name = args.model or ds.model_name(seq.subject)
    model = cached_model(model_name)
    frames = select_frames(seq.frames, args.frames)
    latency(seq, frames[:1], model, spec)  # first use builds the per-model caches and imports Open3D
    profiler = None
    if args.profile:
        from pyinstrument import Profiler

        profiler = Profiler()
    rows = latency(seq, frames, model, spec, profiler)
    wall = throughput(seq, SequenceRef.of(seq), frames, model_name, args.workers, args.chunk)

    warm = [r for r in rows if not r["cold"]]
    cold = [r for r in rows if r["cold"]]
    print(f"{seq.subject}/{seq.name}: {len(frames)} frames ({args.frames}), model {model_name} "
          f"({model.n_vertices} vertices), spec {spec['path']}")
    for name, rs in (("cold", cold), ("warm", warm)):
        if rs:
            print(f"latency {name}: median {np.median([r['wall'] for r in rs]):.2f} s per frame "
                  f"({np.median([r['cpu'] for r in rs]):.2f} s CPU) over {len(rs)} frames")
    print(f"latency all: mean {np.mean([r['wall'] for r in rows]):.2f} s per frame; scan-to-fit mean "
          f"{np.mean([r['scan_mm'] for r in rows]):.2f} mm (median {np.median([r['scan_mm'] for r in rows]):.2f})")
    print(f"throughput: registration stage {wall:.1f} s for {len(frames)} frames with {args.workers} workers "
          f"= {wall / len(frames):.2f} s per frame")
    if profiler is not None:
        from eval.bench.bm_fit import write_profile

        write_profile(profiler, args.profile)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
