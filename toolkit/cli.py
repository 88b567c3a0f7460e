"""The `undercloth` command: parses arguments and calls the stage functions.

Each subcommand has an `_add_<name>(sub)` that declares its arguments and sets
`func` to a `_run_<name>(args)` that imports what it needs and calls it.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys

from tqdm.contrib.logging import logging_redirect_tqdm

from toolkit.errors import UnderclothError
from toolkit.io_atomic import output_folder
from toolkit.results import ABLATIONS


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="undercloth", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log what each step does (-v), and debug messages too (-vv); default: warnings only")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, value in sorted(globals().items()):
        if name.startswith("_add_"):
            value(sub)
    return parser


def _finite(text: str) -> float:
    """argparse type: a finite number (nan and inf are refused)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _add_eval(sub):
    p = sub.add_parser("eval", help="evaluate result folders against a dataset's ground truth and write a report",
                       description="Evaluate every method folder (detailed, fusion, naive, visible_skin, or any folder "
                                   "of per-frame PLY bodies) in the results and write a report folder.")
    p.add_argument("results", nargs="+", metavar="[LABEL=]RESULTS",
                   help="results folder(s) (<out> of `undercloth fit`); LABEL= names its methods LABEL/<method>")
    p.add_argument("--gt", required=True, metavar="ROOT", help="dataset root holding dataset.json and ground_truth/")
    p.add_argument("--out", metavar="DIR", help="report folder (default: <first results>/eval_report)")
    p.add_argument("--methods", nargs="+", metavar="NAME",
                   help="method names or shell patterns to evaluate, in row order (default: all found)")
    p.add_argument("--no-heatmaps", action="store_true", help="skip the rendered heat maps")
    p.set_defaults(func=_run_eval)


def _run_eval(args) -> int:
    from eval.report import report_files, report_tables, run_eval

    report = run_eval(args.results, args.gt, args.out, args.methods, heatmaps=not args.no_heatmaps)
    print("\n".join(report_tables(report) + report_files(report)))
    return 0


def _add_model(sub):
    p = sub.add_parser("model", help="inspect body models")
    actions = p.add_subparsers(dest="action", required=True)
    info = actions.add_parser("info", help="print a body model's sizes, gender, source and licence")
    info.add_argument("model", nargs="?", default="neutral",
                      help="female, male, neutral, test or a model file (.pkl SMPL, .npz); default neutral")
    info.set_defaults(func=_run_model_info)


def _run_model_info(args) -> int:
    from toolkit.body.model import load_model, model_summary

    for key, value in model_summary(load_model(args.model)).items():
        print(f"{key + ':':20s} {value}")
    return 0


def _add_segment(sub):
    p = sub.add_parser("segment", help="label the scans of a sequence skin / garments from its registered templates",
                       description="Fit the colour model on the first frame, solve the MRF on each registered "
                                   "template and write labels/labels.<NNNNNN>.npy (one label per scan vertex: "
                                   "0 skin, 1 upper, 2 lower, 3 further garments) and a labelled preview PNG.")
    p.add_argument("sequence", help="sequence folder (<root>/sequences/<subject>/<garment>_<action>)")
    p.add_argument("--fits", required=True, metavar="DIR",
                   help="registration results: the sequence's folder holding registration/, or the results root")
    p.add_argument("--out", metavar="DIR", help="write labels/ here (default: the sequence's results folder)")
    p.add_argument("--all-cloth", action="store_true", help="ablation: label every point cloth")
    p.add_argument("--no-prior", action="store_true", help="ablation: no semantic body prior")
    p.add_argument("--model", help="body model the registration used (default: the subject's gender)")
    p.set_defaults(func=_run_segment)


def _run_segment(args) -> int:
    from pathlib import Path

    from toolkit.body.model import load_model
    from toolkit.datasets import open_sequence
    from toolkit.results import REGISTRATION, ResultsLayout
    from toolkit.segment.sequence import segment_sequence

    seq = open_sequence(args.sequence)
    fits = ResultsLayout(Path(args.fits), seq.name)
    below = ResultsLayout.of(args.fits, seq.subject, seq.name)
    if not fits.method_dir(REGISTRATION).is_dir() and below.method_dir(REGISTRATION).is_dir():
        fits = below
    model = load_model(args.model or seq.dataset.model_name(seq.subject))
    out = ResultsLayout(Path(args.out), seq.name) if args.out else fits
    summary = segment_sequence(seq, fits, out, model, seq.dataset.spec["segmentation"],
                               all_cloth=args.all_cloth, use_prior=not args.no_prior)
    print(f"labels: {out.labels_dir} ({len(summary['frames'])} frames)")
    return 0


def _add_fit(sub):
    p = sub.add_parser("fit", help="fit the naked body under clothing for every frame of a sequence or dataset")
    p.add_argument("path", help="a dataset root (with sequences/) or one sequence folder")
    p.add_argument("--out", required=True, help="results folder (the results layout of docs/data-layout.md)")
    p.add_argument("--subject", help="only this subject")
    p.add_argument("--sequence", help="only this <garment>_<action> sequence")
    p.add_argument("--frames", help="a:b:step over the sequence's frame list (python slice), e.g. 0:60:3")
    p.add_argument("--all-cloth", action="store_true", help="ablation: label every scan point cloth")
    p.add_argument("--model", help="female, male, neutral or a model file (default: the subject's gender)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--scheduler", default="local",
                   help="'local' (this machine) or the address of a Dask cluster, tcp://host:port")
    p.add_argument("--chunk", type=int,
                   help="consecutive frames per registration task (default 10; each warm-starts from the previous)")
    p.add_argument("--force", action="store_true", help="redo finished frames and stages")
    p.add_argument("--strict", action="store_true", help="stop at an unreadable frame instead of skipping it")
    p.add_argument("--spec", metavar="KIND_OR_YAML",
                   help="data spec to use instead of the dataset's kind: a name in data_specs/ or a YAML file "
                        "(e.g. one with 'extends: buff' that changes weights or solver settings; see README)")
    p.add_argument("--baselines", nargs="*", choices=("naive", "visible_skin"), metavar="NAME",
                   help="also write baseline bodies (naive, visible_skin; no name = both) beside detailed/")
    p.add_argument("--ablations", nargs="+", choices=ABLATIONS, default=(), metavar="NAME",
                   help="after the main run, fusion and refinement again on the same registrations: all_cloth "
                        "(every point cloth) writes all_cloth/fusion/ and all_cloth/detailed/ beside detailed/")
    p.set_defaults(func=_run_fit)


def _run_fit(args) -> int:
    from toolkit.pipeline import BASELINES, FitOptions, fit_path, run_baselines
    from toolkit.summary import baseline_lines, run_lines

    opts = FitOptions(model=args.model, frames=args.frames, all_cloth=args.all_cloth, workers=args.workers,
                      scheduler=args.scheduler, force=args.force, strict=args.strict, chunk=args.chunk,
                      spec=args.spec, ablations=tuple(args.ablations))
    runs = fit_path(args.path, args.out, opts, subject=args.subject, sequence=args.sequence)
    written = {} if args.baselines is None else run_baselines(
        args.out, tuple(args.baselines) or BASELINES, workers=args.workers, scheduler=args.scheduler, force=args.force)
    for run in runs:
        print("\n".join(run_lines(run, args.out)))
    print("\n".join(baseline_lines(written) + [f"results: {args.out}"]))
    return 0


def _add_demo(sub):
    p = sub.add_parser("demo", help="generate a synthetic sequence, fit it, evaluate it (the README's main job)")
    p.add_argument("--out", default="out/demo", help="folder for data, results and report (default out/demo)")
    p.add_argument("--seconds", type=_finite, default=1.0, help="length of the synthetic sequence (default 1 s)")
    p.add_argument("--frames", default="0:60:3", help="frames to fit, a:b:step (default 0:60:3)")
    p.add_argument("--resolution", type=int, default=100_000, help="scan vertices (default 100k)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.set_defaults(func=_run_demo)


def _run_demo(args) -> int:
    from toolkit.apps.demo import run_demo

    run_demo(args.out, seconds=args.seconds, frames=args.frames, resolution=args.resolution,
             workers=args.workers)
    return 0


def _add_synth(sub):
    p = sub.add_parser("synth", help="generate synthetic clothed scan sequences with exact ground truth",
                       description="Write a dataset in the project's layout (dataset.json, sequences/, "
                                   "ground_truth/): BUFF-like (coloured, shortlong/shortshort, tilt_twist_left/"
                                   "hips/shoulders_mill) or INRIA-like (no colour, wide/layered, walk/spin/knee, "
                                   "markers, initial joints). Same seed, same bytes.")
    p.add_argument("--out", required=True, metavar="DIR", help="dataset root to write (or to preview)")
    p.add_argument("--kind", choices=["buff", "inria"], default="buff", help="dataset kind (default buff)")
    p.add_argument("--subjects", type=int, default=1, help="number of subjects (genders alternate; default 1)")
    p.add_argument("--garments", nargs="+", metavar="CODE",
                   help="garment codes (buff: shortlong shortshort; inria: wide layered; either: minimal (no "
                        "clothing), underwear; default: the kind's)")
    p.add_argument("--actions", nargs="+", metavar="NAME",
                   help="actions (default: the kind's three): motions tilt_twist_left hips shoulders_mill walk spin "
                        "knee, or pose families (a different pose every frame) t_pose arms_v arms_crossed "
                        "hands_on_hips hands_behind_back reach_forward leg_raised squat lunge bend_forward turned random")
    p.add_argument("--poses", action="store_true",
                   help="the pose library: every pose family as an action (after any --actions)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--frames", type=int, help="frames per sequence")
    length.add_argument("--seconds", type=_finite, default=2.0, help="sequence length in seconds (default 2)")
    p.add_argument("--resolution", type=int, default=100_000, help="target scan vertices (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--skin-like", choices=["auto", "all", "none"], default="auto",
                   help="upper garment coloured like skin (hard case): every third subject (auto), all, none")
    p.add_argument("--subject-model", choices=["in_model", "out_of_model"], default="in_model",
                   help="in_model: shape and skinning of the fitting model; out_of_model: personal shape outside "
                        "its shape space (belly, muscles, broad field), posed by another rig (default in_model)")
    p.add_argument("--noise-mm", type=_finite, default=1.0, help="scanner noise sigma along the normal (default 1 mm)")
    p.add_argument("--workers", type=int, help="processes making frames (default: the cores, fewer for small "
                                               "jobs; the output does not depend on it)")
    p.add_argument("--preview", nargs="?", const="", metavar="PNG",
                   help="also render one frame (scan, GT body, labels) to PNG (default <out>/preview.png)")
    p.add_argument("--preview-only", action="store_true", help="render the preview of an existing dataset only")
    p.add_argument("--frame", type=int, help="frame number to preview (default: the first)")
    p.add_argument("--sequence", help="sequence folder name to preview (default: the first)")
    p.set_defaults(func=_run_synth)


def _run_synth(args) -> int:
    from pathlib import Path

    from toolkit.synth import SynthConfig, generate, preview_frame

    out = Path(args.out)
    if not args.preview_only:
        from toolkit.synth.poses import FAMILIES

        actions = (args.actions or []) + list(FAMILIES) if args.poses else args.actions
        cfg = SynthConfig(out=out, kind=args.kind, subjects=args.subjects, garments=args.garments,
                          actions=actions, frames=args.frames, seconds=args.seconds,
                          resolution=args.resolution, seed=args.seed, skin_like=args.skin_like,
                          noise_mm=args.noise_mm, workers=args.workers, subject_model=args.subject_model)
        for s in generate(cfg):
            print(f"{s['subject']}/{s['sequence']}: {s['frames']} frames, {s['scan_vertices_mean']:.0f} scan "
                  f"vertices on average ({s['scan_vertices_min']}-{s['scan_vertices_max']}), {s['seconds']:.1f} s")
        print(f"dataset: {out / 'dataset.json'}")
    if args.preview is not None or args.preview_only:
        png = Path(args.preview) if args.preview else out / "preview.png"
        print(f"preview: {preview_frame(out, png, sequence=args.sequence, frame=args.frame)}")
    return 0


def _add_benchmark(sub):
    p = sub.add_parser("benchmark", help="synthetic BUFF/INRIA benchmark: method, all-cloth ablation, baselines, report")
    p.add_argument("--quick", action="store_true",
                   help="a small setting: about 5 minutes with 2 workers on 2 idle cores, longer on shared ones "
                        "(README, 'Measured figures')")
    p.add_argument("--out", default="out/benchmark", help="folder for data, results and report (default out/benchmark)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--scheduler", default="local", help="'local' or a Dask cluster address tcp://host:port")
    p.add_argument("--resolution", type=int, help="scan vertices of the generated data (default 100k)")
    p.set_defaults(func=_run_benchmark)


def _run_benchmark(args) -> int:
    from toolkit.apps.benchmark import run_benchmark

    run_benchmark(args.out, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                  resolution=args.resolution)
    return 0


def _check_out(args) -> None:
    """Before any work: the --out folder (when the command has one) must be a folder this user can write."""
    out = getattr(args, "out", None)
    if out is not None:
        output_folder(out)


def _quiet_stdout() -> None:
    """Send what is left of stdout to /dev/null (its reader has gone, e.g. `| head`)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def _set_up_logging(verbosity: int) -> None:
    """Warnings and errors only by default, INFO with -v, DEBUG with -vv (worker processes log at the same
    level, through this process: toolkit.executor); log lines print above the progress bars."""
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbosity, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger().setLevel(level)


def main(argv: list[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    _set_up_logging(args.verbose)
    try:
        _check_out(args)
        with logging_redirect_tqdm():
            code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except UnderclothError as exc:
        print(f"undercloth: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("undercloth: interrupted; finished results are kept, the same command resumes", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        return 141  # as if killed by SIGPIPE, like other tools in a pipe
    except OSError as exc:  # the file system refused: permissions, a full disk, a file where a folder goes
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"undercloth: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
