"""Where results live: method folders of per-frame bodies, `<out>/<subject>/<garment>_<action>/<method>/<garment>_<action>.<NNNNNN>.ply`.

Any folder of per-frame PLY bodies in this layout is a method (ground truth is
read through `toolkit.datasets.Dataset`).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path

from toolkit.errors import UnderclothError
from toolkit.results import ABLATIONS, DETAILED, NOT_BODIES, ResultsLayout, frame_files

METHOD_ORDER = ("naive", "visible_skin", "registration", "fusion")


@dataclass(frozen=True)
class MethodSource:
    """One method's bodies: `<out>/<subject>/<seq>/<folder>/<seq>.<NNNNNN>.ply`; name is `folder` or `label/folder`."""

    name: str
    out: Path
    folder: str
    label: str | None = None

    def results(self, subject: str, seq: str) -> ResultsLayout:
        """The results layout of one sequence of this method's run."""
        return ResultsLayout.of(self.out, subject, seq)

    def folder_path(self, subject: str, seq: str) -> Path:
        """The method's folder for one sequence."""
        return self.results(subject, seq).method_dir(self.folder)

    def frame_path(self, subject: str, seq: str, frame: int) -> Path:
        """The method's body PLY for one frame."""
        return self.results(subject, seq).frame_file(self.folder, frame, "ply")


def discover_methods(out: str | Path, label: str | None = None, with_registration: bool = False) -> list[MethodSource]:
    """Every method folder under a results folder that holds per-frame bodies, in the report's row order;
    an ablation's (`all_cloth/detailed`, `all_cloth/fusion`, toolkit.results.ABLATIONS) too; with_registration,
    `registration/` too (untextured scans are registered all cloth, so the registration is a body inside the
    clothing, not a clothed template)."""
    out = Path(out)
    if not out.is_dir():
        raise UnderclothError(f"{out}: results folder not found; pass the --out folder of `undercloth fit`")
    folders = set()
    for seq_dir in out.glob("*/*"):
        if not seq_dir.is_dir():
            continue
        inside = [d for a in ABLATIONS if (seq_dir / a).is_dir() for d in (seq_dir / a).iterdir()]
        for d in [*seq_dir.iterdir(), *inside]:
            excluded = d.name in NOT_BODIES and not (with_registration and d.name == "registration")
            if d.is_dir() and not excluded and frame_files(d, seq_dir.name):
                folders.add(d.relative_to(seq_dir).as_posix())
    return sort_methods([MethodSource(name=f if label is None else f"{label}/{f}", out=out, folder=f, label=label)
                         for f in folders])


def _order_key(m: MethodSource):
    ablation, _, stage = m.folder.rpartition("/")
    rank = METHOD_ORDER.index(stage) if stage in METHOD_ORDER else (
        len(METHOD_ORDER) + 1 if stage == DETAILED else len(METHOD_ORDER))
    tier = 0 if rank < METHOD_ORDER.index("fusion") else 1 if ablation else 2  # baselines, ablations, the method
    return (tier, rank, m.label is None, m.name)


def sort_methods(methods: list[MethodSource]) -> list[MethodSource]:
    """Rows from the simplest baseline to the method: naive, visible_skin, registration, an ablation's
    fusion and detailed (all_cloth/...), then fusion, others, `detailed` (labelled runs first)."""
    return sorted(methods, key=_order_key)


def select_methods(methods: list[MethodSource], patterns: list[str] | None) -> list[MethodSource]:
    """Methods whose name matches one of the shell patterns (in the patterns' order), or all when patterns is None."""
    if not patterns:
        return methods
    chosen: list[MethodSource] = []
    for pat in patterns:
        hits = [m for m in methods if fnmatch.fnmatchcase(m.name, pat)]
        if not hits:
            names = ", ".join(m.name for m in methods) or "none"
            raise UnderclothError(f"--methods {pat}: no such method folder in the results (found: {names})")
        chosen.extend(m for m in hits if m not in chosen)
    return chosen


def parse_results_arg(arg: str) -> tuple[str | None, Path]:
    """`DIR` or `LABEL=DIR` -> (label or None, DIR)."""
    label, sep, path = arg.partition("=")
    if sep and label and "/" not in label:
        return label, Path(path)
    return None, Path(arg)


def result_sequences(methods: list[MethodSource]) -> list[tuple[str, str]]:
    """(subject, seq) pairs that at least one method has bodies for, sorted."""
    pairs = set()
    for m in methods:
        for method_dir in m.out.glob(f"*/*/{m.folder}"):
            subject, seq = method_dir.relative_to(m.out).parts[:2]
            if frame_files(method_dir, seq):
                pairs.add((subject, seq))
    return sorted(pairs)
