"""Synthetic clothed scan sequences with exact ground truth, in the project's dataset layout.

`generate(SynthConfig(out, kind="buff" | "inria", ...)) -> list[dict]` writes dataset.json,
scans, ground-truth bodies, labels (and markers, initial joints for INRIA-like data);
`preview_frame(root, png)` renders one frame (scan, ground-truth body, labels).
"""

from toolkit.synth.generate import SynthConfig, generate
from toolkit.synth.preview import preview_frame

__all__ = ["SynthConfig", "generate", "preview_frame"]
