"""The `undercloth` command: parses arguments and calls the stage functions.

Each subcommand has an `_add_<name>(sub)` that declares its arguments and sets
`func` to a `_run_<name>(args)` that imports what it needs and calls it.
"""

from __future__ import annotations

import argparse
import logging
import sys

from toolkit.errors import UnderclothError


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="undercloth", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, value in sorted(globals().items()):
        if name.startswith("_add_"):
            value(sub)
    return parser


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
    from eval.report import run_eval

    report = run_eval(args.results, args.gt, args.out, args.methods, heatmaps=not args.no_heatmaps)
    print(f"report: {report / 'report.md'}")
    return 0


def _add_model(sub):
    p = sub.add_parser("model", help="inspect body models")
    actions = p.add_subparsers(dest="action", required=True)
    info = actions.add_parser("info", help="print a body model's sizes, gender, source and licence")
    info.add_argument("model", nargs="?", default="neutral",
                      help="female, male, neutral, test or a model file (.pkl SMPL, .npz); default neutral")
    info.set_defaults(func=_run_model_info)


def _run_model_info(args) -> int:
    from toolkit.body.formats import model_summary
    from toolkit.body.model import load_model

    for key, value in model_summary(load_model(args.model)).items():
        print(f"{key + ':':20s} {value}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except UnderclothError as exc:
        print(f"undercloth: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
