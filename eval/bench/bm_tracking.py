"""Benchmark of tracking over whole sequences: per-frame errors of fitted results against ground truth.

    python -m eval.bench.bm_tracking LABEL=RESULTS [LABEL=RESULTS ...] --gt DATA [--methods detailed registration]

For every run (the --out folder of `undercloth fit`), sequence and method folder: the per-frame mean
ground-truth-to-estimate error (mm), its median and maximum over the sequence, max / median, the
frames above twice the median, the registration stage's wall seconds per frame (run.json), the mean
CPU seconds of a registration fit (the fits' own timings) and the frames
the run itself names as badly fitted (run.json `tracking.bad_frames`). Errors of `registration` are
those of the clothed template T_cloth (cloth included), of `detailed` the final naked body.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def sequence_rows(label: str, out: Path, ds, methods: list[str]) -> list[dict]:
    """One row per sequence and method of one results folder: the per-frame statistics."""
    from eval.buff import evaluate_buff
    from eval.layout import MethodSource
    from toolkit.results import REGISTRATION

    sources = [MethodSource(name=m, out=out, folder=m, label=label) for m in methods]
    rows = []
    for rec in evaluate_buff(ds, sources, progress=False).sequences:
        err = rec.frame_values()
        frames = np.asarray(rec.frames)[np.isfinite(err)]
        err = err[np.isfinite(err)]
        if not len(err):
            continue
        layout = sources[0].results(rec.subject, rec.seq)
        run = layout.read_run() or {}
        med = float(np.median(err))
        seconds = run.get("timings", {}).get("registration")
        rows.append({"run": label, "sequence": f"{rec.subject}/{rec.seq}", "method": rec.method,
                     "frames": len(err), "median": med, "mean": float(err.mean()), "max": float(err.max()),
                     "worst": int(frames[np.argmax(err)]), "ratio": float(err.max() / med),
                     "above_2x": frames[err > 2 * med].tolist(),
                     "s_per_frame": seconds / max(len(run.get("registered", [])), 1) if seconds else float("nan"),
                     "cpu_per_frame": _fit_cpu(layout.method_dir(REGISTRATION)),
                     "bad_frames": run.get("tracking", {}).get("bad_frames", []),
                     "per_frame": dict(zip(frames.tolist(), err.round(2).tolist()))})
    return rows


def _fit_cpu(folder: Path) -> float:
    """Mean CPU seconds of the registration fits in folder (their npz timings; scan reading not included)."""
    cpu = []
    for path in folder.glob("*.npz"):
        with np.load(path) as z:
            names = z["timing_names"].tolist()
            cpu += [float(z["timing_values"][names.index("cpu")])] if "cpu" in names else []
    return float(np.mean(cpu)) if cpu else float("nan")


def markdown(rows: list[dict]) -> str:
    """The rows as a Markdown table (frame lists shortened)."""
    def frames(v):
        return ", ".join(map(str, v[:8])) + (" ..." if len(v) > 8 else "") if v else "none"

    lines = ["| run | sequence | method | frames | median mm | mean mm | max mm (frame) | max/median | "
             "frames > 2x median | registration s/frame | fit CPU s/frame | named bad |",
             "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['sequence']} | {r['method']} | {r['frames']} | {r['median']:.2f} | "
                     f"{r['mean']:.2f} | {r['max']:.2f} ({r['worst']}) | {r['ratio']:.2f} | "
                     f"{len(r['above_2x'])}: {frames(r['above_2x'])} | {r['s_per_frame']:.2f} | {r['cpu_per_frame']:.2f} | "
                     f"{frames(r['bad_frames'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from eval.layout import parse_results_arg
    from toolkit.datasets import Dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", help="LABEL=RESULTS folders of `undercloth fit`")
    parser.add_argument("--gt", required=True, help="the dataset root with ground truth")
    parser.add_argument("--methods", nargs="+", default=["detailed", "registration"], help="method folders")
    parser.add_argument("--per-frame", action="store_true", help="also print every frame's error")
    args = parser.parse_args(argv)
    ds = Dataset(args.gt)
    rows = []
    for arg in args.results:
        label, out = parse_results_arg(arg)
        rows.extend(sequence_rows(label or out.name, out.absolute(), ds, args.methods))
    print(markdown(rows))
    if args.per_frame:
        for r in rows:
            print(f"{r['run']} {r['sequence']} {r['method']}: "
                  + " ".join(f"{f}:{e:.1f}" for f, e in r["per_frame"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
