"""`undercloth eval`: evaluate every method folder found in results folders against a dataset's ground truth and write a report.

The report folder holds `report.md` (tables, plots, heat maps, timings per
stage, machine and version info), `report.html` (the same in one self-contained
page, with a 3D viewer per sequence), `results.json` (every number), the BUFF
table as Markdown and CSV, and `plots/` and `heatmaps/` PNGs.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import numpy as np

from eval import plots
from eval.buff import (BuffResults, SequenceErrors, Table, buff_table, evaluate_buff, frame_gaps, part_table,
                       part_table_markdown, read_body, table_csv, table_markdown)
from eval.html_report import write_html_report
from eval.inria import LandmarkErrors, cumulative_curve, evaluate_inria, marker_table
from eval.layout import MethodSource, discover_methods, parse_results_arg, select_methods, sort_methods
from eval.metrics import MM_PER_M, surface_error
from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.io_atomic import atomic_path, write_json

TIMINGS_NOTE = ("Each stage's time is from the run that computed it (a stage reused from an earlier run keeps "
                "that run's time); total is their sum; this_run is the wall time of the last `undercloth fit` on the "
                "sequence, less than total when it reused stages.")
SURFACE_HEADING, LANDMARK_HEADING = "## Body surface error (mm)", "## INRIA: landmark error (mm)"
SUMMARY_TABLES = {SURFACE_HEADING: "body surface error, ground truth to estimate (mm):",
                  LANDMARK_HEADING: "landmark error (mm):"}  # what `undercloth eval` prints of its report
VERSIONED = ("undercloth", "numpy", "scipy", "open3d-cpu", "open3d", "matplotlib", "scikit-learn", "potpourri3d")


@dataclass
class Protocol:
    """The data spec's table order and names and its landmark protocol (`eval:` section)."""

    subjects: list[str] = field(default_factory=list)
    garments: list[str] = field(default_factory=list)
    actions: list[str] = field(default_factory=list)
    garment_names: dict[str, str] = field(default_factory=dict)
    correspondence_sets: int = 10
    curve_max_mm: float | None = None
    registration_is_body: bool = False
    heatmap_max_mm: float | None = None
    paper: dict[str, dict[str, float]] = field(default_factory=dict)

    @classmethod
    def from_spec(cls, spec: dict) -> "Protocol":
        """Read the order of subjects (`eval.subject_order`, else the spec's subjects), garments with their
        descriptions, actions, the number of correspondence sets and the landmark curve's range."""
        ev = spec.get("eval") or {}
        garments = spec.get("garments") or {}
        thresholds = ev.get("landmark_thresholds_mm") or []
        return cls(subjects=[str(x) for x in ev.get("subject_order") or spec.get("subjects") or []],
                   garments=list(garments), actions=list(spec.get("actions") or []),
                   garment_names={k: str(v) for k, v in garments.items()},
                   correspondence_sets=int(ev.get("correspondence_sets", 10)),
                   curve_max_mm=float(max(thresholds)) if thresholds else None, paper=ev.get("paper") or {},
                   registration_is_body=not spec.get("colour", True), heatmap_max_mm=ev.get("heatmap_max_mm"))

    def paper_markdown(self) -> str:
        """The published per-motion averages as a Markdown table ('' when the spec has none)."""
        if not self.paper:
            return ""
        actions = list(dict.fromkeys(a for row in self.paper.values() for a in row))
        lines = ["| published | " + " | ".join(a.replace("_", " ") for a in actions) + " |",
                 "|---|" + "---:|" * len(actions)]
        for method, row in self.paper.items():
            lines.append(f"| {method.replace('_', ' ')} | "
                         + " | ".join(f"{row[a]:.2f}" if a in row else "–" for a in actions) + " |")
        return "\n".join(lines) + "\n"


def json_ready(obj):
    """obj with arrays as lists and NaN/inf as None, so results.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [json_ready(v) for v in (obj.tolist() if isinstance(obj, np.ndarray) else obj)]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj.item() if isinstance(obj, np.generic) else obj


def machine_info() -> dict:
    """Machine, Python and package versions, and the git commit of the code, for the report."""
    versions = {}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                                capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": sys.version.split()[0], "versions": versions,
            "commit": commit, "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def read_timings(methods: list[MethodSource], sequences: list[tuple[str, str]]) -> list[dict]:
    """Per-stage timings (s) from each results folder's `run.json` per sequence, with the frames its
    registration named badly fitted and those it segmented short of the data spec (`downgrades`, e.g. a
    scan without colours): [{run, subject, sequence, timings, bad_frames, downgrades}]."""
    rows, seen = [], set()
    for m in methods:
        for subject, seq in sequences:
            results = m.results(subject, seq)
            path = results.run_json
            if (m.out, subject, seq) in seen or not path.is_file():
                continue
            seen.add((m.out, subject, seq))
            run = results.read_run()
            timings = run.get("timings") or {}
            rows.append({"run": m.label or m.out.name, "subject": subject, "sequence": seq,
                         "timings": {k: _seconds(v, path, k) for k, v in timings.items()},
                         "bad_frames": (run.get("tracking") or {}).get("bad_frames", []),
                         "downgrades": run.get("downgrades") or {}})
    return rows


def _seconds(value, path: Path, stage: str) -> float:
    """A stage's time in seconds: a number, or the sum of a list of numbers (e.g. one per frame)."""
    vals = value if isinstance(value, list) else [value]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        raise UnderclothError(f"{path}: timings.{stage} must be seconds (a number or a list of numbers), "
                              f"got {value!r}; fix or delete the file")
    return float(sum(vals))


def timings_markdown(rows: list[dict]) -> str:
    """Timings per stage as a Markdown table: one row per run and sequence, a median row, and a total column
    (the run's own `total` when it records one, else the sum of its stages)."""
    rows = [r if any("total" in x["timings"] for x in rows) else
            {**r, "timings": r["timings"] | {"total": sum(r["timings"].values())}} for r in rows]
    stages = list(dict.fromkeys(k for r in rows for k in r["timings"]))
    lines = ["| run | subject | sequence | " + " | ".join(stages) + " |", "|---|---|---|" + "---:|" * len(stages)]
    for r in rows:
        t = r["timings"]
        lines.append(f"| {r['run']} | {r['subject']} | {r['sequence']} | "
                     + " | ".join(f"{t[s]:.1f}" if s in t else "–" for s in stages) + " |")
    med = [np.median([r["timings"][s] for r in rows if s in r["timings"]]) for s in stages]
    lines.append("| **median** | | | " + " | ".join(f"{v:.1f}" for v in med) + " |")
    return "\n".join(lines) + "\n"


def heatmap_frame(records: list[SequenceErrors]) -> int | None:
    """The middle ground-truth frame that every method of one sequence has a body for, or None."""
    common = [f for f in records[0].frames if all(f not in r.missing for r in records)]
    return common[len(common) // 2] if common else None


def render_heatmaps(ds: Dataset, methods: list[MethodSource], records: list[SequenceErrors], path: Path,
                    vmax_mm: float | None) -> Path | None:
    """Figure 2 style PNG for one sequence: ground truth beside every method's body coloured by its error (mm) on
    [0, vmax_mm] (None: from the errors shown)."""
    from eval.render import HeatPanel, heatmap_figure

    frame = heatmap_frame(records)
    if frame is None:
        return None
    subject, seq = records[0].subject, records[0].seq
    gt_V, gt_F = ds.sequence(subject, seq).gt_body(frame)
    panels = [HeatPanel("ground truth", gt_V, gt_F, None)]
    by_name = {m.name: m for m in methods}
    for r in records:
        V, F = read_body(by_name[r.method].frame_path(subject, seq, frame), ds.scale)
        panels.append(HeatPanel(r.method, V, F, surface_error(gt_V, gt_F, V, F).est_to_gt * MM_PER_M))
    note = (f"Frame {frame}: the middle one of the frames every method has a body for.\nColour: each body vertex's "
            "distance to the ground-truth surface in this frame (magenta: beyond the scale),\nso a panel's mean "
            "differs from the table's, which is ground truth to estimate over all frames.")
    return heatmap_figure(panels, path, vmax_mm, title=f"{subject} {seq} frame {frame}", note=note)


def coverage_lines(records: list[SequenceErrors]) -> list[str]:
    """Which ground-truth frames of a sequence were evaluated (those with results) and, per method, any it lacks."""
    evaluated, gaps = frame_gaps(records)
    steps = set(np.diff(evaluated).tolist())
    which = (f"{evaluated[0]} to {evaluated[-1]}, every {steps.pop()}" if len(steps) == 1
             else ", ".join(map(str, evaluated)))
    lines = ([f"Evaluated on the {len(evaluated)} of {len(records[0].frames)} ground-truth frames that have "
              f"results: {which}.", ""] if len(evaluated) < len(records[0].frames) else [])
    return lines + [f"- {name}: no body for {len(g)} of these frames ({', '.join(map(str, g))})"
                    for name, g in gaps.items() if g]


def unposed_note(res: BuffResults) -> str:
    """Why methods show "–" in the unposed table ('' when every method has unposed errors)."""
    without = [m for m in res.methods if not any(u is not None for r in res.sequences if r.method == m
                                                 for u in r.unposed)]
    if not without:
        return ""
    return (f"{', '.join(without)}: – because their bodies have no skinning beside them (a `.npz` with "
            "`vertex_transforms`, or pose, trans, beta and T_Est of the run's model), so they cannot be unposed.\n")


def _md_image(report_dir: Path, path: Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(report_dir).as_posix()})"


def buff_section(report_dir: Path, ds: Dataset, methods: list[MethodSource], res: BuffResults,
                 proto: Protocol, heatmaps: bool) -> tuple[list[str], dict]:
    """Markdown lines and JSON tables of the BUFF part; writes the table files, plots and heat maps."""
    order = dict(subjects=proto.subjects, garments=proto.garments, actions=proto.actions)
    tables: dict[str, Table] = {d: buff_table(res, d, **order) for d in ("forward", "symmetric")}
    unposed = any(u is not None for s in res.sequences for u in s.unposed)
    if unposed:
        tables["unposed"] = buff_table(res, "forward", unposed=True, **order)
    md = {name: table_markdown(t, proto.garment_names) for name, t in tables.items()}
    for name, t in tables.items():
        with atomic_path(report_dir / f"buff_table_{name}.md") as tmp:
            tmp.write_text(md[name])
        with atomic_path(report_dir / f"buff_table_{name}.csv") as tmp:
            tmp.write_text(table_csv(t))
    lines = [SURFACE_HEADING, "",
             "Mean distance from each ground-truth vertex to the estimated surface in the same pose; "
             "a sequence's number is the mean over its frames (supplementary Table 1 layout).", "",
             md["forward"], ""]
    if proto.paper:
        lines += ["The paper's averages on the real BUFF data, for reference:", "", proto.paper_markdown(), ""]
    parts = part_table(res, proto.garments)
    if parts:
        lines += ["By body part (ground truth to estimate, mm; parts of the body model's segmentation, arms and legs "
                  "whole, the neck with the head; mean over each cloth style's sequences):", "",
                  part_table_markdown(parts, proto.garment_names), ""]
    lines += ["Symmetric (mean of ground truth to estimate and estimate to ground truth):", "",
              md["symmetric"], ""]
    if unposed:
        lines += ["Unposed: each estimate unposed with its own skinning against the ground truth in the zero pose "
                  "(the frame's body unposed, or the subject's minimal body). Pose errors drop out; what a free-form "
                  "template absorbed of them stays.", "", md["unposed"], unposed_note(res), ""]
    bars = plots.plot_table_bars(tables["forward"], report_dir / "plots" / "buff_table.png", proto.garment_names)
    lines += [_md_image(report_dir, bars, "BUFF table as bars"), ""]
    groups: dict[tuple[str, str], list[SequenceErrors]] = {}
    for s in res.sequences:
        groups.setdefault((s.subject, s.seq), []).append(s)
    lines += ["### Per sequence", ""]
    for (subject, seq), recs in sorted(groups.items()):
        p = plots.plot_frame_errors(recs, report_dir / "plots" / f"frames_{subject}_{seq}.png",
                                    f"{subject} {seq}: error per frame")
        lines += [f"#### {subject} {seq}", "", _md_image(report_dir, p, f"error per frame {subject} {seq}"), ""]
        lines += coverage_lines(recs)
        if heatmaps:
            h = render_heatmaps(ds, methods, recs, report_dir / "heatmaps" / f"{subject}_{seq}.png",
                                proto.heatmap_max_mm)
            if h is not None:
                lines += ["", _md_image(report_dir, h, f"heat maps {subject} {seq}")]
        lines.append("")
    if res.no_ground_truth:
        lines += ["Sequences without per-frame ground truth (not evaluated): "
                  + ", ".join(f"{s}/{q}" for s, q in res.no_ground_truth), ""]
    return lines, {**{k: t.as_dict() for k, t in tables.items()}, "parts": parts}


def inria_section(report_dir: Path, marks: list[LandmarkErrors], proto: Protocol) -> tuple[list[str], dict]:
    """Markdown lines and JSON curves of the landmark part; writes the curve plots."""
    methods = list(dict.fromkeys(m.method for m in marks))
    pooled = {m: np.concatenate([r.errors.ravel() for r in marks if r.method == m]) for m in methods}
    curves = {m: cumulative_curve(e, proto.curve_max_mm) for m, e in pooled.items()}
    p = plots.plot_landmark_curves(curves, report_dir / "plots" / "landmark_curves.png", "all sequences")
    lines = [LANDMARK_HEADING, "",
             f"Marker-to-vertex error with correspondences found automatically in {proto.correspondence_sets} "
             "frames per sequence and averaged over frames and correspondence sets.", "",
             "| method | mean | median | 95th pct | measured |", "|---|---:|---:|---:|---:|"]
    for m, e in pooled.items():
        f = e[np.isfinite(e)]
        lines.append(f"| {m} | {f.mean():.2f} | {np.median(f):.2f} | {np.percentile(f, 95):.2f} | {f.size} |"
                     if f.size else f"| {m} | – | – | – | 0 |")
    lines += ["", _md_image(report_dir, p, "landmark curves"), "", "Mean error per marker (mm), by body region:", "",
              marker_table(marks), ""]
    for subject, seq in sorted({(r.subject, r.seq) for r in marks}):
        recs = [r for r in marks if (r.subject, r.seq) == (subject, seq)]
        q = plots.plot_landmark_frames({r.method: (r.frames, r.frame_mean()) for r in recs},
                                       report_dir / "plots" / f"landmarks_{subject}_{seq}.png", f"{subject} {seq}")
        lines += [f"#### {subject} {seq}", "", _md_image(report_dir, q, f"landmark error per frame {subject} {seq}"), ""]
    return lines, {m: {"d_mm": c[0], "share": c[1]} for m, c in curves.items()}


def machine_markdown(info: dict) -> list[str]:
    """Machine and version lines."""
    vers = ", ".join(f"{k} {v}" for k, v in info["versions"].items())
    return ["## Machine and versions", "",
            f"- {info['platform']}, {info['processor']}, {info['cpu_count']} CPUs, Python {info['python']}",
            f"- {vers}", f"- code commit {info['commit'] or 'unknown'}, evaluated {info['date']}", ""]


def run_eval(results: list[str], gt_root: str | Path, out: str | Path | None = None,
             method_patterns: list[str] | None = None, heatmaps: bool = True, progress: bool = True) -> Path:
    """Evaluate every method folder in the results folders (`DIR` or `LABEL=DIR`) and write the report folder; returns it."""
    ds = Dataset(gt_root)
    proto = Protocol.from_spec(ds.spec)
    found: list[MethodSource] = []
    for arg in results:
        label, path = parse_results_arg(arg)
        found += discover_methods(path, label, with_registration=proto.registration_is_body
                                  or "registration" in (method_patterns or []))
    methods = select_methods(sort_methods(found), method_patterns)
    if not methods:
        raise UnderclothError(f"{', '.join(results)}: no method folders with per-frame bodies "
                              "(<out>/<subject>/<garment>_<action>/<method>/<garment>_<action>.<NNNNNN>.ply)")
    report_dir = Path(out) if out else parse_results_arg(results[0])[1] / "eval_report"
    buff = evaluate_buff(ds, methods, progress)
    marks = evaluate_inria(ds, methods, proto.correspondence_sets, progress)
    info = machine_info()
    lines = [f"# Evaluation of {', '.join(m.name for m in methods)}", "",
             f"Ground truth: `{gt_root}` ({ds.kind}, {ds.units}); results: "
             + ", ".join(f"`{r}`" for r in results), ""]
    doc = {"ground_truth": str(gt_root), "kind": ds.kind, "units": ds.units, "results": results,
           "methods": [m.name for m in methods], "machine": info}
    if buff.sequences:
        blines, doc["buff_tables"] = buff_section(report_dir, ds, methods, buff, proto, heatmaps)
        lines += blines
    doc["buff"] = buff.as_dict()
    if marks:
        ilines, doc["landmark_curves"] = inria_section(report_dir, marks, proto)
        lines += ilines
    doc["landmarks"] = [m.as_dict() for m in marks]
    if not buff.sequences and not marks:
        lines += ["No result sequence had per-frame ground-truth bodies or markers: nothing was measured.", ""]
    seqs = sorted({(s.subject, s.seq) for s in buff.sequences} | {(m.subject, m.seq) for m in marks})
    timings = read_timings(methods, seqs)
    doc["timings"] = timings
    if timings:
        lines += ["## Timings per stage (s)", "", timings_markdown(timings), TIMINGS_NOTE, ""]
        bad = [f"- {r['run']} {r['subject']}/{r['sequence']}: frames {', '.join(map(str, r['bad_frames']))}"
               for r in timings if r["bad_frames"]]
        lines += ["## Frames fitted much worse than their neighbours", "", *(bad or ["none"]), ""]
        down = [f"- {r['run']} {r['subject']}/{r['sequence']} frame {int(f)}: {d['problem']}; {d['done']}"
                for r in timings for f, d in sorted(r["downgrades"].items())]
        if down:
            lines += ["## Frames segmented without the colours their data kind has", "", *down, ""]
    lines += machine_markdown(info)
    write_json(report_dir / "results.json", json_ready(doc))
    with atomic_path(report_dir / "report.md") as tmp:
        tmp.write_text("\n".join(lines))
    write_html_report(report_dir, ds, methods, buff.sequences, proto.heatmap_max_mm)
    return report_dir


def table_after(markdown: str, heading: str) -> list[str]:
    """The lines of the first Markdown table after the line `heading` ([] when there is none)."""
    lines = markdown.splitlines()
    if heading not in lines:
        return []
    rest = lines[lines.index(heading) + 1:]
    start = next((i for i, line in enumerate(rest) if line.startswith("|")), len(rest))
    end = next((i for i in range(start, len(rest)) if not rest[i].startswith("|")), len(rest))
    return rest[start:end]


def report_tables(report_dir: Path) -> list[str]:
    """The error tables (surface, landmarks) of a report folder's report.md, each under a title: what
    `undercloth eval`, `demo` and `benchmark` print."""
    text = (report_dir / "report.md").read_text()
    return [line for heading, title in SUMMARY_TABLES.items() if (table := table_after(text, heading))
            for line in [title, *table]] or ["nothing was measured: no result sequence has ground truth"]


def report_files(report_dir: Path, pictures: tuple[str, ...] = ()) -> list[str]:
    """Where a report folder's report.md, report.html and pictures are (and the other `pictures` given)."""
    found = [str(report_dir / d) for d in ("heatmaps", "plots") if (report_dir / d).is_dir()] + list(pictures)
    lines = [f"report:   {report_dir / 'report.md'}", f"          {report_dir / 'report.html'} (with a 3D viewer)"]
    return lines + ([f"pictures: {', '.join(found)}"] if found else [])
