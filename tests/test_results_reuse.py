"""Results on disk are reused only when intact and made with this run's settings: a damaged result
file is redone, a setting that changes a result (spec weights, --all-cloth, --model, frames) redoes
the stages it affects, a fit interrupted mid-stage (Ctrl-C, kill -9) resumes to the same results, and
two runs never write one results folder at once."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toolkit.body.model import load_model
from toolkit.errors import UnderclothError
from toolkit.fit.frame import FrameFit
from toolkit.pipeline import FitOptions, fit_path, run_baselines
from toolkit.provenance import LOCK

pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"
BASE = dict(model="test", frames="0:2")


@pytest.fixture(scope="module")
def dataset(small_buff):
    return small_buff(3)


@pytest.fixture(scope="module")
def fitted(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("base")
    fit_path(dataset, out, FitOptions(**BASE))
    return out


def _contents(folder: Path) -> dict:
    """Every result file but the run records: arrays of .npz/.npy files (timings left out), bytes of others."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_dir() or p.suffix == ".json":
            continue
        key = str(p.relative_to(folder))
        if p.suffix == ".npz":
            with np.load(p) as z:
                out[key] = {k: z[k].tobytes() for k in z.files if k != "timing_values"}
        elif p.suffix == ".npy":
            out[key] = np.load(p).tobytes()
        else:
            out[key] = p.read_bytes()
    return out


def _mtimes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*.np[zy]")}


def test_damaged_frame_fit_is_a_clear_error(tmp_path):
    rng = np.random.default_rng(0)
    fit = FrameFit(pose=rng.normal(size=(24, 3)), trans=np.zeros(3), beta=np.zeros(10),
                   T_Est=rng.normal(size=(50, 3)), vertices=rng.normal(size=(50, 3)), faces=np.zeros((4, 3), int),
                   energies={"total": 1.0}, iterations=3, timings={"fit": 0.5})
    path = tmp_path / "fit.npz"
    fit.save(path, ply=False)
    blob = path.read_bytes()
    for cut in range(0, len(blob), max(1, len(blob) // 40)):
        path.write_bytes(blob[:cut])
        with pytest.raises(UnderclothError, match="fit.npz: cannot read frame fit"):
            FrameFit.load(path)
    damaged = bytearray(blob)
    damaged[len(blob) // 3: len(blob) // 3 + 20] = bytes(20)
    path.write_bytes(bytes(damaged))
    with pytest.raises(UnderclothError, match="fit.npz"):
        FrameFit.load(path)


def test_same_settings_reuse_everything_and_damaged_files_are_redone(dataset, fitted, tmp_path, caplog):
    out = tmp_path / "out"
    shutil.copytree(fitted, out)
    seq_dir = out / "00001" / SEQ
    reg = seq_dir / "registration" / f"{SEQ}.000001.npz"
    reg.write_bytes(reg.read_bytes()[:100])
    fu = seq_dir / "fusion" / "fusion_mesh.npz"
    fu.write_bytes(fu.read_bytes()[:-50])
    run = fit_path(dataset, out, FitOptions(**BASE))[0]
    assert run["reused"]["registration"] == 1 and run["registered"] == [1, 2]
    assert _contents(seq_dir) == _contents(fitted / "00001" / SEQ)

    cut, short = seq_dir / "labels" / "labels.000001.npy", seq_dir / "labels" / "labels.000002.npy"
    cut.write_bytes(cut.read_bytes()[:-10])
    np.save(short, np.load(short)[:-1])
    run = fit_path(dataset, out, FitOptions(**BASE))[0]
    assert run["reused"]["registration"] == 2 and run["reused"]["segmentation"] == 0
    assert all(any(str(p) in m and "damaged labels" in m for m in caplog.messages) for p in (cut, short))
    assert _contents(seq_dir) == _contents(fitted / "00001" / SEQ)
    assert fit_path(dataset, out, FitOptions(**BASE))[0]["reused"]["segmentation"] == 2


@pytest.mark.parametrize("change, first_redone", [
    (dict(all_cloth=True), "labels"),
    (dict(frames="0:3"), "registration"),
    (dict(spec="fit5.yaml"), "registration"),
    (dict(model="shifted.npz"), "registration"),
])
def test_a_changed_setting_redoes_what_it_affects(dataset, fitted, tmp_path, change, first_redone):
    if "spec" in change:
        change["spec"] = str(tmp_path / change["spec"])
        Path(change["spec"]).write_text("extends: buff\nweights: {fit: 5}\n")
    if "model" in change:
        m = load_model("test")
        m.v_template = m.v_template * 1.03
        change["model"] = str(tmp_path / change["model"])
        m.save(change["model"])
    out = tmp_path / "out"
    shutil.copytree(fitted, out)
    seq_dir = out / "00001" / SEQ
    before = _mtimes(seq_dir)
    run = fit_path(dataset, out, FitOptions(**{**BASE, **change}))[0]
    after = _mtimes(seq_dir)
    order = ["registration", "labels", "fusion", "detailed"]
    for folder in order:
        old = {k: v for k, v in before.items() if k.startswith(folder + "/")}
        new = {k: v for k, v in after.items() if k.startswith(folder + "/")}
        if order.index(folder) < order.index(first_redone):
            assert new == old, f"{folder} should be reused"
        else:
            assert new and not set(old.items()) & set(new.items()), f"{folder} should be redone"
    assert run["reused"]["registration"] == (2 if first_redone == "labels" else 0)
    assert run["settings"]["all_cloth"] == bool(change.get("all_cloth"))
    if "all_cloth" in change:  # the redone bodies are those of a fresh all-cloth fit
        fit_path(dataset, tmp_path / "fresh", FitOptions(**{**BASE, **change}))
        fresh = _contents(tmp_path / "fresh" / "00001" / SEQ)
        mine = _contents(seq_dir)
        assert {k: v for k, v in mine.items() if k.startswith("detailed/")} == {
            k: v for k, v in fresh.items() if k.startswith("detailed/")}


def test_baselines_are_redone_with_what_they_are_made_from(dataset, fitted, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(fitted, out)
    seq_dir, name = out / "00001" / SEQ, f"00001/{SEQ}/"
    assert run_baselines(out) == {name + "naive": 2, name + "visible_skin": 2}
    assert run_baselines(out) == {name + "naive": 0, name + "visible_skin": 0}
    record = seq_dir / "provenance.json"
    assert {"naive", "visible_skin"} <= set(json.loads(record.read_text())["stages"])
    naive, skin = _contents(seq_dir / "naive"), _contents(seq_dir / "visible_skin")

    fit_path(dataset, out, FitOptions(**BASE, all_cloth=True))  # new labels: visible_skin goes with the old ones
    assert not (seq_dir / "visible_skin").exists() and _contents(seq_dir / "naive") == naive
    assert run_baselines(out) == {name + "naive": 0, name + "visible_skin": 2}
    assert _contents(seq_dir / "visible_skin") != skin
    fresh = tmp_path / "fresh"
    shutil.copytree(out, fresh)
    run_baselines(fresh, ("visible_skin",), force=True)
    assert _contents(seq_dir / "visible_skin") == _contents(fresh / "00001" / SEQ / "visible_skin")

    stages = json.loads(record.read_text())["stages"]
    record.write_text(json.dumps({"stages": {**stages, "naive": "made with other settings"}}))
    assert run_baselines(out, ("naive",)) == {name + "naive": 2}
    del stages["registration"]
    record.write_text(json.dumps({"stages": stages}))
    with pytest.raises(UnderclothError, match="no record of the settings that made its registration"):
        run_baselines(out, ("naive",))


def _start_fit(dataset, out):
    """`undercloth fit` in its own process group, with Ctrl-C handled as in a terminal (a child inherits
    an ignored SIGINT from its parent, which a test runner with clusters and pools may have set)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    args = ["fit", str(dataset), "--out", str(out), "--model", "test", "--workers", "2", "--chunk", "1"]
    cli = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
           f"sys.argv = ['undercloth', *{args!r}]; runpy.run_module('toolkit.cli', run_name='__main__')")
    return subprocess.Popen([sys.executable, "-c", cli], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            start_new_session=True)


def _interrupt_when(proc, folder: Path, sig) -> str:
    """Send `sig` to the fit's process group once `folder` holds a frame fit; its stderr."""
    while not list(folder.glob("*.npz")):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    os.killpg(proc.pid, sig)
    return proc.communicate(timeout=300)[1].decode()


def test_interrupted_fit_resumes_to_the_same_results(dataset, tmp_path):
    out, options = tmp_path / "interrupted", FitOptions(model="test", workers=2, chunk=1)
    seq_dir = out / "00001" / SEQ
    proc = _start_fit(dataset, out)
    err = _interrupt_when(proc, seq_dir / "registration", signal.SIGINT)
    assert proc.returncode == 130 and "Traceback" not in err
    assert err.count("undercloth: interrupted") == 1
    assert not list(out.rglob("*.part")) and not (seq_dir / LOCK).exists()

    proc = _start_fit(dataset, out)
    _interrupt_when(proc, seq_dir / "detailed", signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL and (seq_dir / LOCK).exists()  # left by the killed run

    fit_path(dataset, out, options)
    fit_path(dataset, tmp_path / "reference", options)
    resumed, reference = _contents(seq_dir), _contents(tmp_path / "reference" / "00001" / SEQ)
    assert resumed.keys() == reference.keys()
    assert [k for k in reference if resumed[k] != reference[k]] == []


def test_a_second_run_into_the_same_folder_is_refused(dataset, tmp_path):
    out = tmp_path / "busy"
    proc = _start_fit(dataset, out)
    lock = out / "00001" / SEQ / LOCK
    while not lock.exists():
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    try:
        with pytest.raises(UnderclothError, match=f"another undercloth run \\(pid {proc.pid} "):
            fit_path(dataset, out, FitOptions(**BASE))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.communicate(timeout=300)
