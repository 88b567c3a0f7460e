"""The registration benchmark prints latency and pipeline throughput for a tiny synthetic sequence."""

import re

import pytest

from eval.bench.bm_register import main
from toolkit.synth.generate import SynthConfig, generate

pytestmark = pytest.mark.slow


def test_prints_latency_and_throughput(tmp_path, capsys):
    root = tmp_path / "data"
    generate(SynthConfig(out=root, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"], frames=4,
                         resolution=20_000, seed=1, models={"female": "test", "male": "test"}), progress=False)
    assert main(["--data", str(root), "--model", "test", "--frames", "0:4", "--workers", "2", "--chunk", "2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"latency cold: median [\d.]+ s per frame .* over 1 frames", out)
    assert re.search(r"latency warm: median [\d.]+ s per frame .* over 3 frames", out)
    scan_mm = float(re.search(r"scan-to-fit mean ([\d.]+) mm", out).group(1))
    assert 0 < scan_mm < 5
    assert re.search(r"throughput: registration stage [\d.]+ s for 4 frames with 2 workers", out)
