"""`undercloth demo`: the whole job on the embedded defaults.

Generates a short synthetic BUFF-like sequence with the shipped body model,
runs the pipeline (registration, segmentation, fusion, detail refinement) and
the naive baseline on it, evaluates against the exact ground truth and prints
the error table and where the results and pictures are.
"""

from __future__ import annotations

import logging
from pathlib import Path

from eval.report import run_eval
from toolkit.io_atomic import output_folder
from toolkit.pipeline import FitOptions, fit_path, run_baselines, select_frames
from toolkit.specs import load_spec
from toolkit.synth.generate import SynthConfig, frame_count, generate

log = logging.getLogger(__name__)


def first_table(markdown: str) -> str:
    """The first Markdown table of a report (the body surface error table), as text."""
    lines = markdown.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("|")), None)
    if start is None:
        return markdown
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(["body surface error, ground truth to estimate (mm):"] + lines[start:end])


def run_demo(out: str | Path, seconds: float = 1.0, frames: str = "0:60:3", resolution: int = 100_000,
             workers: int = 2, seed: int = 0) -> Path:
    """Generate (or reuse) `<out>/data`, fit into `<out>/results`, report into `<out>/report`."""
    out = output_folder(out)
    data, results, report = out / "data", out / "results", out / "report"
    config = SynthConfig(out=data, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"],
                         seconds=seconds, resolution=resolution, seed=seed)
    select_frames(list(range(frame_count(config, load_spec("buff")["fps"]))), frames)
    if not (data / "dataset.json").is_file():
        print(f"generating a synthetic BUFF-like sequence in {data} ...")
        generate(config)
    print(f"fitting frames {frames} into {results} ...")
    runs = fit_path(data, results, FitOptions(frames=frames, workers=workers))
    run_baselines(results, ("naive",), workers=workers)
    report_dir = run_eval([str(results)], str(data), str(report), None, heatmaps=True)
    print(first_table((report_dir / "report.md").read_text()))
    for run in runs:
        t = run["timings"]
        print(f"{run['subject']}/{run['sequence']}: {len(run['registered'])} frames, total {t['total']:.0f} s "
              f"(registration {t['registration']:.0f} s, segmentation {t['segmentation']:.0f} s, "
              f"fusion {t['fusion']:.0f} s, refinement {t['refinement']:.0f} s)")
    print(f"results: {results}\nreport:  {report_dir / 'report.md'}\n"
          f"pictures: {report_dir / 'heatmaps'}, {report_dir / 'plots'}, {results}/*/*/labels/*.png")
    return report_dir
