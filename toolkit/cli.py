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
