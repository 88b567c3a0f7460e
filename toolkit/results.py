"""The results layout: where every stage of a sequence's fit writes its files (docs/data-layout.md).

    <out>/<subject>/<garment>_<action>/
      run.json
      registration/<seq>.<NNNNNN>.npz/.ply    labels/labels.<NNNNNN>.npy, vertex_labels.<NNNNNN>.npy, ...
      fusion/fusion_scan.ply, fusion_mesh.npz  fusion/<seq>.<NNNNNN>.ply
      detailed/<seq>.<NNNNNN>.npz/.ply         naive/, visible_skin/, any other method folder
      scans/<seq>.<NNNNNN>.npz                 each scan cleaned once for all stages
      all_cloth/fusion/, all_cloth/detailed/   the all-cloth ablation's fusion and detailed bodies (`--ablations`)

`ResultsLayout` names each of these paths; nothing else builds them.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

from toolkit.errors import UnderclothError
from toolkit.io_atomic import write_json

FRAME_DIGITS = 6
REGISTRATION, LABELS, FUSION, DETAILED, SCANS = "registration", "labels", "fusion", "detailed", "scans"
NOT_BODIES = (REGISTRATION, LABELS, SCANS)  # folders of a sequence that hold no per-frame bodies of a method
ABLATIONS = ("all_cloth",)  # ablations of the later stages on the same registrations, each in its own folder
ABLATED = (FUSION, DETAILED)  # the stages' folders an ablation has of its own


def frame_name(seq: str, frame: int, ext: str = "ply") -> str:
    """`<seq>.<NNNNNN>.<ext>`, the name of a frame's file in every per-frame folder."""
    return f"{seq}.{frame:0{FRAME_DIGITS}d}.{ext}"


def frame_files(folder: Path, seq: str) -> dict[int, Path]:
    """Frame number -> PLY path of the `<seq>.<NNNNNN>.ply` files in folder (empty if none or no folder)."""
    if not folder.is_dir():
        return {}
    pat = re.compile(rf"^{re.escape(seq)}\.(\d{{{FRAME_DIGITS}}})\.ply$")
    found = {}
    for p in folder.iterdir():
        m = pat.match(p.name)
        if m:
            found[int(m.group(1))] = p
    return dict(sorted(found.items()))


@dataclass(frozen=True)
class ResultsLayout:
    """The results of one sequence: `folder` (usually `<out>/<subject>/<sequence>`) and the sequence's
    name `sequence` (the stem of every per-frame file). An ablation's layout (`ablated`) has its own
    fusion and detailed folders, `<folder>/<ablation>/fusion/` and `<folder>/<ablation>/detailed/`, and
    shares the rest (registrations, labels, cleaned scans, run.json) with the main run."""

    folder: Path
    sequence: str
    ablation: str | None = None

    @classmethod
    def of(cls, out: str | Path, subject: str, sequence: str) -> "ResultsLayout":
        """The layout of `<out>/<subject>/<sequence>`."""
        return cls(Path(out) / subject / sequence, sequence)

    @classmethod
    def runs(cls, out: str | Path) -> list["ResultsLayout"]:
        """Every fitted sequence under a results folder (those with a run.json), sorted."""
        return [cls(p.parent, p.parent.name) for p in sorted(Path(out).glob("*/*/run.json"))]

    def ablated(self, ablation: str) -> "ResultsLayout":
        """The layout of one of the ABLATIONS of this sequence's fit."""
        return replace(self, ablation=ablation)

    def method_dir(self, method: str) -> Path:
        """The folder of a stage or method's per-frame files (registration, fusion, detailed, naive, ...)."""
        if self.ablation is not None and method in ABLATED:
            return self.folder / self.ablation / method
        return self.folder / method

    def frame_file(self, method: str, frame: int, ext: str = "npz") -> Path:
        """`<method>/<seq>.<NNNNNN>.<ext>`: a frame fit (.npz) or its posed mesh (.ply)."""
        return self.method_dir(method) / frame_name(self.sequence, frame, ext)

    def registration(self, frame: int, ext: str = "npz") -> Path:
        """Stage 1: the clothed template T_cloth registered to the frame's scan."""
        return self.frame_file(REGISTRATION, frame, ext)

    def detailed(self, frame: int, ext: str = "npz") -> Path:
        """Stage 5: the frame's detailed naked body."""
        return self.frame_file(DETAILED, frame, ext)

    def posed_fusion(self, frame: int) -> Path:
        """T_Fu posed in the frame (.ply)."""
        return self.frame_file(FUSION, frame, "ply")

    def cleaned_scan(self, frame: int) -> Path:
        """The frame's scan as the stages fit it, read and cleaned once (toolkit.scan.cache; .npz)."""
        return self.frame_file(SCANS, frame, "npz")

    def is_done(self, method: str, frame: int) -> bool:
        """Whether a frame's fit of a stage or baseline is complete (its .npz and .ply both written)."""
        return self.frame_file(method, frame, "npz").is_file() and self.frame_file(method, frame, "ply").is_file()

    @property
    def labels_dir(self) -> Path:
        return self.folder / LABELS

    def labels(self, frame: int) -> Path:
        """Stage 2: one label per scan vertex, in file order."""
        return self.labels_dir / f"labels.{frame:0{FRAME_DIGITS}d}.npy"

    def vertex_labels(self, frame: int) -> Path:
        """Stage 2: one label per template vertex."""
        return self.labels_dir / f"vertex_labels.{frame:0{FRAME_DIGITS}d}.npy"

    def labels_preview(self, frame: int) -> Path:
        """Stage 2: the frame's labels as a picture."""
        return self.labels_dir / f"labels.{frame:0{FRAME_DIGITS}d}.png"

    def skin_confidence(self, frame: int) -> Path:
        """Stage 2 without colour: the frame's P(skin) per scan vertex (float16)."""
        return self.labels_dir / f"skin_confidence.{frame:0{FRAME_DIGITS}d}.npy"

    @property
    def geometry(self) -> Path:
        """Stage 2 without colour: the sequence's hug and slide per template vertex (.npz)."""
        return self.labels_dir / "geometry.npz"

    @property
    def appearance(self) -> Path:
        """Stage 2: the colour model fitted on the first frame (.npz, with a .json beside it)."""
        return self.labels_dir / "appearance.npz"

    @property
    def segment_summary(self) -> Path:
        """`undercloth segment`'s summary (settings, per-frame label counts and timings)."""
        return self.labels_dir / "segment.json"

    @property
    def fusion_scan(self) -> Path:
        """Stage 3: the sampled frames unposed into the zero pose (.ply)."""
        return self.method_dir(FUSION) / "fusion_scan.ply"

    @property
    def fusion_scan_labels(self) -> Path:
        """Stage 3: the fusion scan's labels (.npy)."""
        return self.method_dir(FUSION) / "fusion_scan_labels.npy"

    @property
    def fusion_mesh(self) -> Path:
        """Stage 4: T_Fu and beta in the zero pose (.npz, with its .ply beside it)."""
        return self.method_dir(FUSION) / "fusion_mesh.npz"

    @property
    def run_json(self) -> Path:
        return self.folder / "run.json"

    def read_run(self) -> dict | None:
        """The sequence's run.json (settings, versions, timings), or None when there is none."""
        if not self.run_json.is_file():
            return None
        try:
            return json.loads(self.run_json.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UnderclothError(f"{self.run_json}: cannot read run.json ({exc}); re-run the sequence or "
                                  "delete the file") from exc

    def write_run(self, run: dict) -> None:
        """Write run.json atomically."""
        write_json(self.run_json, run)
