"""Benchmark of the synthetic generator: time to write one 2-second 60 fps sequence of ~100k-vertex
scans (scans, ground-truth bodies, labels), whole command and per frame, wall and CPU time.

    python -m eval.bench.bm_synth [--kind buff] [--garment shortlong] [--action hips] [--seconds 2]
                               [--resolution 100000] [--workers N] [--repeats 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _cpu_seconds() -> float:
    """CPU time of this process and its finished worker processes (s)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main(argv: list[str] | None = None) -> int:
    from toolkit.synth import SynthConfig, generate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=["buff", "inria"], default="buff")
    parser.add_argument("--garment", default="shortlong")
    parser.add_argument("--action", default="hips")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--resolution", type=int, default=100_000)
    parser.add_argument("--workers", type=int, help="frame worker processes (default: the cores)")
    parser.add_argument("--repeats", type=int, default=1, help="runs; the median is printed")
    parser.add_argument("--out", help="dataset folder (default: a temporary one, deleted afterwards)")
    args = parser.parse_args(argv)
    walls, cpus, seq = [], [], None
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(args.out) / f"run{r}" if args.out else Path(tmp)
            cfg = SynthConfig(out=out, kind=args.kind, garments=[args.garment], actions=[args.action],
                              seconds=args.seconds, resolution=args.resolution, seed=r,
                              workers=args.workers)
            t0, c0 = time.perf_counter(), _cpu_seconds()
            seq = generate(cfg, progress=False)[0]
            walls.append(time.perf_counter() - t0)
            cpus.append(_cpu_seconds() - c0)
    wall, cpu = float(np.median(walls)), float(np.median(cpus))
    print(f"synth {args.kind} {args.garment}_{args.action}: {seq['frames']} frames, scan vertices "
          f"{seq['scan_vertices_mean']:.0f} mean ({seq['scan_vertices_min']}-{seq['scan_vertices_max']})")
    print(f"total (median of {args.repeats}): {wall:.1f} s wall, {cpu:.1f} s CPU (with worker processes); "
          f"{1e3 * wall / seq['frames']:.0f} ms wall per frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
