"""Benchmark of a fit's peak memory as the number of frames grows (it should stay flat).

    python -m eval.bench.bm_memory [--data ROOT] [--frames 10 100] [--resolution 100000] [--workers 1]

Runs `undercloth fit ROOT --frames 0:N` in a fresh process for each N on the
first sequence of ROOT (without --data, a synthetic BUFF-like sequence of
max(N) frames is generated first under --out) and prints, per N, the wall
time, the kernel's peak resident set of the largest process of the run
(ru_maxrss; with --workers > 1 the largest of the main and worker processes)
and the peak sum over the run's process tree sampled every 0.2 s, with the
stage (from run.json's timings) in which each sampled peak fell.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

from toolkit.results import ResultsLayout

_MEASURE = ("import resource, subprocess, sys; log = open(sys.argv[1], 'w'); "
            "rc = subprocess.call(sys.argv[2:], stdout=log, stderr=subprocess.STDOUT); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(rc)")


def peak_memory(argv: list[str], log: Path, period_s: float = 0.2) -> dict:
    """Run argv in a child process; wall seconds, peak RSS of its largest process and of its whole tree (MB),
    and the tree's sampled RSS as (seconds from the start, bytes) pairs."""
    import psutil

    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _MEASURE, str(log), *argv], stdout=subprocess.PIPE, text=True)
    watch = psutil.Process(proc.pid)
    samples = []
    while proc.poll() is None:
        try:
            samples.append((time.perf_counter() - t0, sum(_rss(p) for p in watch.children(recursive=True))))
        except psutil.NoSuchProcess:
            pass
        time.sleep(period_s)
    out = proc.stdout.read().split()
    if proc.returncode != 0 or not out:
        raise RuntimeError(f"{shlex.join(argv)} failed (exit {proc.returncode}); see {log}")
    return {"seconds": time.perf_counter() - t0, "max_process_mb": int(out[-1]) / 1024,
            "tree_mb": max((b for _, b in samples), default=0) / 2**20, "samples": samples}


def stage_peaks(samples: list[tuple[float, int]], timings: dict, seconds: float) -> dict[str, float]:
    """Peak sampled RSS (MB) per stage, the stages placed back to back before the run's end by their timings
    (run.json's `timings`)."""
    stages = [k for k in ("registration", "segmentation", "fusion", "refinement") if k in timings]
    start = seconds - sum(timings[k] for k in stages)
    peaks, edge = {"setup": 0.0}, start
    bounds = [("setup", start)]
    for k in stages:
        edge += timings[k]
        bounds.append((k, edge))
    for t, b in samples:
        stage = next((k for k, end in bounds if t <= end), stages[-1])
        peaks[stage] = max(peaks.get(stage, 0.0), b / 2**20)
    return peaks


def _rss(p) -> int:
    import psutil

    try:
        return p.memory_info().rss
    except psutil.NoSuchProcess:
        return 0


def synthetic_sequence(root: Path, frames: int, resolution: int) -> Path:
    """A one-sequence BUFF-like dataset with `frames` frames at `resolution` vertices (reused when present)."""
    from toolkit.datasets import Dataset
    from toolkit.synth import SynthConfig, generate

    if (root / "dataset.json").is_file() and len(Dataset(root).sequences()[0].frames) >= frames:
        return root
    generate(SynthConfig(out=root, garments=["shortlong"], actions=["hips"], frames=frames, resolution=resolution))
    return root


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.bench.bm_memory", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="dataset root (default: generate one under --out)")
    p.add_argument("--out", default="out/bench_memory", help="folder for the generated data and the fits")
    p.add_argument("--frames", type=int, nargs="+", default=[10, 100], help="frame counts to fit (default 10 100)")
    p.add_argument("--resolution", type=int, default=100_000, help="scan vertices when generating (default 100k)")
    p.add_argument("--workers", type=int, default=1, help="fit worker processes (default 1)")
    p.add_argument("--model", help="body model passed to undercloth fit (default: the subject's gender)")
    args = p.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(args.data) if args.data else synthetic_sequence(out / "data", max(args.frames), args.resolution)
    rows = []
    for n in args.frames:
        fit_out = out / f"fit_{n}"
        cmd = [sys.executable, "-m", "toolkit.cli", "fit", str(data), "--out", str(fit_out), "--frames", f"0:{n}",
               "--workers", str(args.workers), "--force"] + (["--model", args.model] if args.model else [])
        print(f"$ {shlex.join(cmd)}", flush=True)
        r = peak_memory(cmd, out / f"fit_{n}.log")
        rows.append((n, r))
        print(f"  {n} frames: {r['seconds']:.0f} s, peak RSS {r['max_process_mb']:.0f} MB (largest process), "
              f"{r['tree_mb']:.0f} MB (process tree, sampled)", flush=True)
        runs = ResultsLayout.runs(fit_out)
        if runs:
            peaks = stage_peaks(r["samples"], runs[0].read_run()["timings"], r["seconds"])
            print("  sampled peak per stage (MB): " + ", ".join(f"{k} {v:.0f}" for k, v in peaks.items()), flush=True)
    print("\nframes  wall_s  peak_rss_process_MB  peak_rss_tree_MB")
    for n, r in rows:
        print(f"{n:6d}  {r['seconds']:6.0f}  {r['max_process_mb']:19.0f}  {r['tree_mb']:16.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
