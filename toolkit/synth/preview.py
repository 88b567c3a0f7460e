"""Preview pictures of a synthetic frame: the scan (its colours, or grey), the ground-truth body and
the ground-truth labels, side by side, from the front and the back, with a label legend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError
from toolkit.render import label_colors, label_legend, render_mesh, save_panels


def frame_files(root: Path, subject: str | None, sequence: str | None, frame: int | None) -> dict:
    """Paths of one frame of a dataset root: scan, gt body, labels (first subject/sequence/frame by default)."""
    seq_root = root / "sequences"
    subjects = sorted(p.name for p in seq_root.iterdir() if p.is_dir()) if seq_root.is_dir() else []
    if not subjects:
        raise UnderclothError(f"{seq_root}: no subjects; generate data first with `undercloth synth --out {root}`")
    subject = subject or subjects[0]
    seqs = sorted(p.name for p in (seq_root / subject).iterdir() if p.is_dir()) if (seq_root / subject).is_dir() else []
    if not seqs or (sequence is not None and sequence not in seqs):
        raise UnderclothError(f"{seq_root / subject}: sequence {sequence or '(any)'} not found; have {', '.join(seqs)}")
    sequence = sequence or seqs[0]
    scans = sorted((seq_root / subject / sequence).glob(f"{sequence}.*.ply"))
    if not scans:
        raise UnderclothError(f"{seq_root / subject / sequence}: no scan frames")
    nums = [p.name.split(".")[-2] for p in scans]
    num = nums[0] if frame is None else f"{frame:06d}"
    if num not in nums:
        raise UnderclothError(f"{seq_root / subject / sequence}: frame {num} not found (have {nums[0]}..{nums[-1]})")
    gt = root / "ground_truth" / subject / sequence
    return {"scan": seq_root / subject / sequence / f"{sequence}.{num}.ply", "body": gt / f"{sequence}.{num}.ply",
            "labels": gt / f"labels.{num}.npy", "subject": subject, "sequence": sequence, "frame": int(num)}


def preview_frame(root: str | Path, out: str | Path, subject: str | None = None, sequence: str | None = None,
                  frame: int | None = None, size: int = 560) -> Path:
    """Render scan, ground-truth body and labels of one frame (front row, back row) to a PNG."""
    from toolkit.scan import read_ply
    from toolkit.segment.appearance import CLASS_NAMES

    files = frame_files(Path(root), subject, sequence, frame)
    ply = read_ply(files["scan"])
    V = np.stack([ply.vertex[a].astype(np.float64) for a in "xyz"], axis=1)
    F = ply.faces if ply.faces is not None else np.zeros((0, 3), np.int64)
    colors = (np.stack([ply.vertex[c] for c in ("red", "green", "blue")], axis=1)
              if "red" in ply.vertex else None)
    body = read_ply(files["body"])
    BV = np.stack([body.vertex[a].astype(np.float64) for a in "xyz"], axis=1)
    labels = np.load(files["labels"]) if files["labels"].exists() else None
    panels = []
    for view in ("front", "back"):
        panels += [(f"scan, {view}", render_mesh(V, F, colors, size, view)),
                   (f"ground-truth body, {view}", render_mesh(BV, body.faces, None, size, view))]
        if labels is not None:
            panels.append((f"ground-truth labels, {view}", render_mesh(V, F, label_colors(labels), size, view)))
    return save_panels(out, panels, f"{files['subject']}/{files['sequence']} frame {files['frame']}: scan and its exact ground truth",
                       label_legend(CLASS_NAMES) if labels is not None else None, columns=len(panels) // 2)
