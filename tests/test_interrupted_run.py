"""An `undercloth fit` interrupted mid-stage (Ctrl-C during registration, kill -9 during refinement)
resumes to the same results as an uninterrupted run; Ctrl-C prints one line and exits 130."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toolkit.pipeline import FitOptions, fit_path
from toolkit.synth.generate import SynthConfig, generate

pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"
OPTIONS = dict(model="test", workers=2, chunk=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    generate(SynthConfig(out=root, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"], frames=3,
                         resolution=3000, seed=1, models={"female": "test", "male": "test"}), progress=False)
    return root


def _start_fit(dataset, out):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    args = ["fit", str(dataset), "--out", str(out), "--model", "test", "--workers", "2", "--chunk", "1"]
    return subprocess.Popen([sys.executable, "-m", "toolkit.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, start_new_session=True)


def _interrupt_when(proc, folder: Path, sig) -> str:
    """Send `sig` to the fit's process group once `folder` holds a frame fit; its stderr."""
    while not list(folder.glob("*.npz")):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    os.killpg(proc.pid, sig)
    return proc.communicate(timeout=300)[1].decode()


def _contents(folder: Path) -> dict:
    """Every result file but run.json: arrays of .npz/.npy files, bytes of the others."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_dir() or p.name == "run.json":
            continue
        key = str(p.relative_to(folder))
        if p.suffix == ".npz":
            with np.load(p) as z:
                out[key] = {k: z[k] for k in z.files if k != "timing_values"}
        elif p.suffix == ".npy":
            out[key] = np.load(p)
        else:
            out[key] = p.read_bytes()
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and np.array_equal(a, b)
    return a == b


def test_interrupted_fit_resumes_to_the_same_results(dataset, tmp_path):
    out = tmp_path / "interrupted"
    seq_dir = out / "00001" / SEQ
    proc = _start_fit(dataset, out)
    err = _interrupt_when(proc, seq_dir / "registration", signal.SIGINT)
    assert proc.returncode == 130 and "Traceback" not in err
    assert err.count("undercloth: interrupted") == 1
    assert not list(out.rglob("*.part"))

    proc = _start_fit(dataset, out)
    _interrupt_when(proc, seq_dir / "detailed", signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL

    fit_path(dataset, out, FitOptions(**OPTIONS))
    fit_path(dataset, tmp_path / "reference", FitOptions(**OPTIONS))
    resumed, reference = _contents(seq_dir), _contents(tmp_path / "reference" / "00001" / SEQ)
    assert [k for k in resumed if k.endswith(".part")] == []
    assert resumed.keys() == reference.keys()
    assert all(_same(resumed[k], reference[k]) for k in reference), [
        k for k in reference if not _same(resumed[k], reference[k])]
