"""`undercloth demo`: the whole job on the embedded defaults.

Generates a short synthetic BUFF-like sequence with the shipped body model,
runs the pipeline (registration, segmentation, fusion, detail refinement) and
the naive baseline on it, evaluates against the exact ground truth and prints
the error table and where the results and pictures are.
"""

from __future__ import annotations

import logging
from pathlib import Path

from eval.report import report_files, report_tables, run_eval
from toolkit.io_atomic import output_folder
from toolkit.pipeline import FitOptions, fit_path, run_baselines, select_frames
from toolkit.specs import load_spec
from toolkit.summary import baseline_lines, run_lines
from toolkit.synth.generate import SynthConfig, frame_count, generate

log = logging.getLogger(__name__)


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
    else:
        print(f"using the synthetic sequence an earlier run generated in {data}")
    print(f"fitting frames {frames} into {results} ...")
    runs = fit_path(data, results, FitOptions(frames=frames, workers=workers))
    written = run_baselines(results, ("naive",), workers=workers)
    report_dir = run_eval([str(results)], str(data), str(report), None, heatmaps=True)
    lines = report_tables(report_dir) + [line for run in runs for line in run_lines(run, results)]
    lines += baseline_lines(written) + report_files(report_dir, (f"{results}/*/*/labels/*.png",))
    print("\n".join(lines))
    return report_dir
