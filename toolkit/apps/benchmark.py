"""`undercloth benchmark`: generate (or reuse) synthetic BUFF- and INRIA-like data, run the method,
the all-cloth ablation and both baselines, and write one report folder.

Layout under `--out`: `data/buff`, `data/inria`, `data/buff_out_of_model` (generated datasets; the
last one's subjects have personal shapes outside the models' shape space and are posed by another
rig, see `toolkit.synth.subject`, and include a naked sequence), `results/buff` (detailed, fusion,
naive, visible_skin, and the all-cloth ablation on the same registrations in all_cloth/),
`results/inria`, `results/buff_out_of_model` (naive, all_cloth/), and `report/` (report.md with the
BUFF tables, per-part errors, landmark curves, plots, heat maps, timings per stage and machine info;
report.html in each dataset's folder).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.report import report_tables, run_eval
from toolkit.io_atomic import atomic_path
from toolkit.pipeline import FitOptions, fit_path, run_baselines
from toolkit.summary import baseline_lines, run_lines, seconds
from toolkit.synth.generate import SynthConfig, generate

METHOD_ROWS = ["naive", "visible_skin", "all_cloth/detailed", "fusion", "detailed"]
OUT_OF_MODEL_ROWS = ["naive", "registration", "all_cloth/detailed", "fusion", "detailed"]


@dataclass(frozen=True)
class Plan:
    """What the benchmark generates and fits: subjects, garments and actions per kind (the
    out-of-model BUFF-like set does the BUFF actions), seconds per sequence, frames fitted (a:b:step)
    and scan resolution."""

    subjects: int
    buff_garments: tuple[str, ...]
    buff_actions: tuple[str, ...]
    inria_garments: tuple[str, ...]
    inria_actions: tuple[str, ...]
    out_of_model_garments: tuple[str, ...]
    seconds: float
    frames: str
    resolution: int


QUICK = Plan(subjects=1, buff_garments=("shortlong", "shortshort"), buff_actions=("hips",),
             inria_garments=("wide",), inria_actions=("walk",),
             out_of_model_garments=("minimal", "shortlong", "shortshort"), seconds=0.5, frames="0:30:3",
             resolution=100_000)
FULL = Plan(subjects=2, buff_garments=("shortlong", "shortshort"),
            buff_actions=("tilt_twist_left", "hips", "shoulders_mill"), inria_garments=("wide", "layered"),
            inria_actions=("walk", "spin", "knee"),
            out_of_model_garments=("minimal", "underwear", "shortlong", "shortshort"), seconds=2.0, frames="0::3",
            resolution=100_000)


def _generate(root: Path, kind: str, plan: Plan, garments, actions, seed: int,
              subject_model: str = "in_model") -> None:
    if (root / "dataset.json").is_file():
        return
    print(f"generating {kind}-like data ({subject_model} subjects) in {root} ...")
    generate(SynthConfig(out=root, kind=kind, subjects=plan.subjects, garments=list(garments),
                         actions=list(actions), seconds=plan.seconds, resolution=plan.resolution, seed=seed,
                         subject_model=subject_model))


def _merge_reports(parts: dict[str, Path], out: Path, header: list[str]) -> Path:
    """One report.md from the per-dataset reports, with their links re-rooted into their folders."""
    lines = list(header)
    for name, folder in parts.items():
        text = (folder / "report.md").read_text()
        text = re.sub(r"\]\((?!https?:|/)([^)]+)\)", lambda m: f"]({name}/{m.group(1)})", text)
        lines += re.sub(r"^(#+) ", r"#\1 ", text, flags=re.M).splitlines() + [""]
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return out / "report.md"


def ordering_check(results_json: Path) -> list[str]:
    """Lines saying whether detailed < all cloth < visible-skin and naive holds on the BUFF averages."""
    blocks = json.loads(results_json.read_text()).get("buff_tables", {}).get("forward", {}).get("blocks", {})
    per_method: dict[str, list[float]] = {}
    for rows in blocks.values():
        for method, row in rows.items():
            if row.get("average") is not None:
                per_method.setdefault(method, []).append(row["average"])
    avg = {m: float(np.mean(v)) for m, v in per_method.items()}
    order = [m for m in ("detailed", "all_cloth/detailed", "visible_skin", "naive") if m in avg]
    if len(order) < 2:
        return []
    ok = all(avg[order[i]] < avg[m] for i in range(len(order)) for m in order[i + 1:] if not
             {order[i], m} == {"visible_skin", "naive"})
    head = [m for m in order if m in ("detailed", "all_cloth/detailed")]
    tail = [m for m in order if m not in head]
    text = " < ".join([f"{m} {avg[m]:.2f}" for m in head] + ([", ".join(f"{m} {avg[m]:.2f}" for m in tail)]
                                                             if tail else []))
    return [f"Expected ordering of the BUFF averages (mm): {text}: {'holds' if ok else 'does NOT hold'}.", ""]


def run_benchmark(out: str | Path, quick: bool = False, workers: int = 2, scheduler: str = "local",
                  resolution: int | None = None, seed: int = 0) -> Path:
    """Run the whole benchmark into `out` and return the path of its report.md."""
    plan = QUICK if quick else FULL
    if resolution:
        plan = Plan(**{**plan.__dict__, "resolution": resolution})
    out = Path(out)
    data, results, report = out / "data", out / "results", out / "report"
    t0 = time.perf_counter()
    _generate(data / "buff", "buff", plan, plan.buff_garments, plan.buff_actions, seed)
    _generate(data / "inria", "inria", plan, plan.inria_garments, plan.inria_actions, seed + 1)
    _generate(data / "buff_out_of_model", "buff", plan, plan.out_of_model_garments, plan.buff_actions, seed + 2,
              "out_of_model")
    t_data = time.perf_counter() - t0
    opts = dict(frames=plan.frames, workers=workers, scheduler=scheduler)
    fits = {"buff": (("all_cloth",), ("naive", "visible_skin")), "inria": ((), ("naive",)),
            "buff_out_of_model": (("all_cloth",), ("naive",))}  # dataset: ablations, baselines

    t0, lines = time.perf_counter(), []
    for name, (ablations, baselines) in fits.items():
        runs = fit_path(data / name, results / name, FitOptions(ablations=ablations, **opts))
        written = run_baselines(results / name, baselines, workers=workers, scheduler=scheduler)
        lines += [line for run in runs for line in run_lines(run, results / name)] + baseline_lines(written)
    t_fit = time.perf_counter() - t0

    buff_report = run_eval([str(results / "buff")], data / "buff", report / "buff", METHOD_ROWS)
    inria_report = run_eval([str(results / "inria")], data / "inria", report / "inria",
                            ["naive", "registration", "fusion", "detailed"])
    oom_report = run_eval([str(results / "buff_out_of_model")], data / "buff_out_of_model",
                          report / "buff_out_of_model", OUT_OF_MODEL_ROWS)
    header = [f"# undercloth benchmark ({'quick' if quick else 'full'})", "",
              f"Synthetic data: {plan.subjects} subject(s); BUFF-like {', '.join(plan.buff_garments)} x "
              f"{', '.join(plan.buff_actions)}; INRIA-like {', '.join(plan.inria_garments)} x "
              f"{', '.join(plan.inria_actions)}; out-of-model BUFF-like {', '.join(plan.out_of_model_garments)} "
              f"(shape outside the shape space, another rig; `registration` is T_cloth, the body on a naked "
              f"scan); {plan.seconds:g} s at 60 fps, ~{plan.resolution} scan vertices, "
              f"frames {plan.frames} fitted. Wall time: data {t_data:.0f} s, fitting {t_fit:.0f} s "
              f"({workers} workers).", ""]
    order = ordering_check(buff_report / "results.json")
    order += ["Out of model: " + line for line in ordering_check(oom_report / "results.json")[:1]] + [""]
    parts = {"buff": buff_report, "inria": inria_report, "buff_out_of_model": oom_report}
    path = _merge_reports(parts, report, header + order)
    for name, folder in parts.items():
        lines += [f"{name}:", *report_tables(folder)]
    lines += [line for line in order if line] + [f"wall time: data {seconds(t_data)}, fitting {seconds(t_fit)} "
                                                 f"({workers} workers); report: {path}"]
    lines += [f"  {folder / 'report.html'} (with a 3D viewer)" for folder in parts.values()]
    print("\n".join(lines))
    return path
