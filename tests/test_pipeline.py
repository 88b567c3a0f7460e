"""The whole pipeline on a short synthetic sequence: outputs, resume, ablation, bad input."""

import json
import shutil

import numpy as np
import pytest

from eval.metrics import surface_error
from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.pipeline import FitOptions, fit_path
from toolkit.scan import read_mesh, write_ply
from toolkit.synth.generate import SynthConfig, generate

pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    generate(SynthConfig(out=root, kind="buff", subjects=1, garments=["shortlong"], actions=["hips"],
                         frames=24, resolution=20_000, seed=3, models={"female": "test", "male": "test"}),
             progress=False)
    return root


@pytest.fixture(scope="module")
def fitted(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    runs = fit_path(dataset, out, FitOptions(model="test", frames="0:24:4", workers=2))
    return out, runs[0]


def _mean_error(dataset, out, method, frame):
    seq = Dataset(dataset).sequence("00001", SEQ)
    gt_V, gt_F = seq.gt_body(frame)
    V, F = read_mesh(out / "00001" / SEQ / method / f"{SEQ}.{frame:06d}.ply")
    return surface_error(gt_V, gt_F, V * 1e-3, F).forward.mean


def test_writes_the_results_layout(fitted):
    out, run = fitted
    d = out / "00001" / SEQ
    frames = run["registered"]
    assert len(frames) == 6 and run["fusion_frames"] == [frames[0], frames[5]]
    for f in frames:
        for stage in ("registration", "detailed"):
            assert (d / stage / f"{SEQ}.{f:06d}.ply").is_file() and (d / stage / f"{SEQ}.{f:06d}.npz").is_file()
        assert (d / "fusion" / f"{SEQ}.{f:06d}.ply").is_file()
    for name in ("fusion_scan.ply", "fusion_mesh.ply", "fusion_mesh.npz"):
        assert (d / "fusion" / name).is_file()
    stored = json.loads((d / "run.json").read_text())
    assert set(stored["timings"]) >= {"registration", "segmentation", "fusion", "refinement", "total"}
    assert stored["model"] == "test" and stored["units"] == "mm" and stored["versions"]["numpy"]
    assert not list(d.rglob("*.part"))


def test_labels_cover_every_scan_vertex(dataset, fitted):
    out, run = fitted
    seq = Dataset(dataset).sequence("00001", SEQ)
    for f in run["registered"][:2]:
        labels = np.load(out / "00001" / SEQ / "labels" / f"labels.{f:06d}.npy")
        truth = seq.gt_labels(f)
        assert labels.shape == truth.shape
        assert np.mean((labels == 0) == (truth == 0)) > 0.9


def test_detailed_body_beats_the_clothed_registration(dataset, fitted):
    out, run = fitted
    f = run["registered"][2]
    detailed = _mean_error(dataset, out, "detailed", f)
    clothed = _mean_error(dataset, out, "registration", f)
    assert detailed < 0.75 * clothed


def test_resume_skips_finished_work(dataset, fitted):
    out, run = fitted
    d = out / "00001" / SEQ
    before = {p: p.stat().st_mtime_ns for p in d.rglob("*.npz")}
    again = fit_path(dataset, out, FitOptions(model="test", frames="0:24:4"))[0]
    assert {p: p.stat().st_mtime_ns for p in d.rglob("*.npz")} == before
    assert again["reused"]["registration"] == len(run["registered"])
    assert again["timings"]["registration"] == pytest.approx(run["timings"]["registration"])


def test_unreadable_frame_is_skipped_or_stops_with_strict(dataset, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(dataset, root)
    scan = root / "sequences" / "00001" / SEQ / f"{SEQ}.000005.ply"
    scan.write_bytes(scan.read_bytes()[:300])
    with pytest.raises(UnderclothError, match="000005"):
        fit_path(root, tmp_path / "strict", FitOptions(model="test", frames="0:8:4", strict=True))
    run = fit_path(root, tmp_path / "lenient", FitOptions(model="test", frames="0:8:4"))[0]
    assert run["registered"] == [1] and any("000005" in w for w in run["warnings"])
    assert any("one frame" in w for w in run["warnings"])
    assert (tmp_path / "lenient" / "00001" / SEQ / "detailed" / f"{SEQ}.000001.ply").is_file()


def test_sequence_folder_without_dataset_json_far_from_origin(dataset, tmp_path):
    seq_dir = tmp_path / SEQ
    seq_dir.mkdir()
    for f in (1, 2):
        V, F = read_mesh(dataset / "sequences" / "00001" / SEQ / f"{SEQ}.{f:06d}.ply")
        write_ply(seq_dir / f"{SEQ}.{f:06d}.ply", V + np.array([5000.0, 0.0, -3000.0]), F)
    run = fit_path(seq_dir, tmp_path / "out", FitOptions(model="test", all_cloth=True))[0]
    assert run["units"] == "mm" and run["registered"] == [1, 2]
    body, _ = read_mesh(tmp_path / "out" / run["subject"] / SEQ / "detailed" / f"{SEQ}.000001.ply")
    scan, _ = read_mesh(seq_dir / f"{SEQ}.000001.ply")
    assert np.abs(np.median(body, 0) - np.median(scan, 0)).max() < 60


def test_spec_file_replaces_the_dataset_spec_in_the_workers(dataset, fitted, tmp_path):
    from toolkit.body import load_model
    from toolkit.fit.frame import FrameFit

    spec = tmp_path / "no_free_form.yaml"
    spec.write_text("extends: buff\nsolver: {iterations_free: 0, iterations_free_warm: 0}\n")
    out = tmp_path / "out"
    run = fit_path(dataset, out, FitOptions(model="test", frames="0:8:4", workers=2, chunk=1, spec=str(spec)))[0]
    assert run["spec"] == str(spec) and run["registered"] == [1, 5]
    model = load_model("test")

    def displacement(root, f):
        reg = FrameFit.load(root / "00001" / SEQ / "registration" / f"{SEQ}.{f:06d}.npz")
        return np.abs(reg.T_Est - model.rest_shape(reg.beta)).max()

    assert max(displacement(out, f) for f in (1, 5)) < 1e-9  # no free-form stage ran in either task
    assert displacement(fitted[0], 5) > 1e-4


def test_misspelt_spec_key_names_the_file(dataset, tmp_path):
    spec = tmp_path / "typo.yaml"
    spec.write_text("extends: buff\nsolver: {iterations_fre: 0}\n")
    with pytest.raises(UnderclothError, match="typo.yaml.*iterations_fre.*did you mean"):
        fit_path(dataset, tmp_path / "out", FitOptions(model="test", frames="0:8:4", spec=str(spec)))


def test_far_vertex_is_dropped_and_recorded(dataset, tmp_path):
    from toolkit.scan import read_ply

    root = tmp_path / "data"
    shutil.copytree(dataset, root)
    scan = root / "sequences" / "00001" / SEQ / f"{SEQ}.000001.ply"
    ply = read_ply(scan)
    pts = np.column_stack([ply.vertex[c] for c in "xyz"]).astype(np.float64)
    pts[7] = 1e20
    write_ply(scan, pts, ply.faces, colors=np.column_stack([ply.vertex[c] for c in ("red", "green", "blue")]))
    run = fit_path(root, tmp_path / "out", FitOptions(model="test", frames="0:1"))[0]
    assert run["registered"] == [1] and run["cleaning"]["000001"]["far_outliers"] == 1
    assert any("000001" in w and "1 far outliers" in w for w in run["warnings"])
