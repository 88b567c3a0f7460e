"""Dataset readers on small layouts written in tmp_path."""

import json
import logging

import numpy as np
import pytest

from toolkit.datasets import Dataset, open_sequence, split_sequence_name
from toolkit.errors import UnderclothError
from toolkit.io_atomic import write_npz
from toolkit.scan import write_ply


@pytest.fixture
def make_layout(person_mesh_mm):
    """Write a small dataset: every subject has every sequence with `frames`; GT optional."""
    return lambda root, *args, **kw: _write_layout(root, person_mesh_mm(12, 16), *args, **kw)


def _write_layout(root, mesh, meta=None, frames=(3, 1, 2), gt=True, subjects=("00005", "00096"),
                  names=("shortlong_tilt_twist_left", "shortshort_hips")):
    V, F = mesh
    if meta is not None:
        root.mkdir(parents=True, exist_ok=True)
        (root / "dataset.json").write_text(json.dumps(meta))
    for s in subjects:
        for name in names:
            seq = root / "sequences" / s / name
            for f in frames:
                write_ply(seq / f"{name}.{f:06d}.ply", V + f, F, colors=np.full((len(V), 3), 0.5))
            if gt:
                g = root / "ground_truth" / s / name
                for f in frames:
                    write_ply(g / f"{name}.{f:06d}.ply", V * 0.98 + f, F)
                    np.save(g / f"labels.{f:06d}.npy", (np.arange(len(V)) % 3).astype(np.int32))
                write_npz(g / "markers.npz", positions=np.full((len(frames), 2, 3), 1000.0),
                          names=np.array(["LSHO", "RSHO"]))
                write_npz(seq / "init_joints.npz", positions=np.zeros((len(frames), 24, 3)))
        if gt:
            write_ply(root / "ground_truth" / s / f"{s}_minimal.ply", V * 0.97, F)
    return V, F


def test_listing_and_metadata(tmp_path, make_layout):
    meta = {"kind": "inria", "units": "mm", "fps": 50, "subjects": {"00005": {"gender": "female"}}}
    make_layout(tmp_path, meta)
    ds = Dataset(tmp_path)
    assert ds.kind == "inria" and ds.units == "mm" and ds.fps == 50 and ds.scale == 1e-3
    assert ds.spec["weights"]["skin"] == 100 and ds.spec["colour"] is False
    assert ds.subjects == ["00005", "00096"]
    assert ds.sequence_names("00005") == ["shortlong_tilt_twist_left", "shortshort_hips"]
    assert [(s.subject, s.name) for s in ds.sequences()][1:3] == [("00005", "shortshort_hips"),
                                                                  ("00096", "shortlong_tilt_twist_left")]
    assert ds.gender("00005") == "female" and ds.gender("00096") is None
    seq = ds.sequence("00096", "shortlong_tilt_twist_left")
    assert (seq.garment, seq.action) == ("shortlong", "tilt_twist_left")
    assert seq.frames == [1, 2, 3] and len(seq) == 3
    assert seq.time(3) == pytest.approx(3 / 50)
    assert seq.scan_path(2).name == "shortlong_tilt_twist_left.000002.ply"


def test_lazy_scans_in_metres(tmp_path, make_layout):
    V, F = make_layout(tmp_path, {"kind": "buff", "units": "mm"})
    seq = Dataset(tmp_path).sequences()[0]
    scan = seq.load_scan(2)
    assert np.allclose(scan.points, (V + 2) / 1000) and np.array_equal(scan.faces, F)
    assert scan.colors is not None
    frames = [f for f, _ in seq.scans(frames=[3, 1])]
    assert frames == [3, 1]
    assert seq.load_scan(1, clean=True).n_points == len(V)
    with pytest.raises(UnderclothError, match="no frame 000007"):
        seq.load_scan(7)


def test_ground_truth(tmp_path, make_layout):
    V, F = make_layout(tmp_path, {"kind": "buff", "units": "mm"})
    ds = Dataset(tmp_path)
    seq = ds.sequence("00005", "shortshort_hips")
    Vg, Fg = seq.gt_body(2)
    assert np.allclose(Vg, (V * 0.98 + 2) / 1000) and np.array_equal(Fg, F)
    labels = seq.gt_labels(1)
    assert labels.dtype == np.int64 and len(labels) == len(V)
    m = seq.markers()
    assert m["positions"].shape == (3, 2, 3) and np.allclose(m["positions"], 1.0)
    assert list(m["names"]) == ["LSHO", "RSHO"]
    assert seq.init_joints().shape == (3, 24, 3)
    Vm, _ = ds.minimal_body("00096")
    assert np.allclose(Vm, V * 0.97 / 1000)


def test_real_buff_without_metadata_or_ground_truth(tmp_path, caplog, make_layout):
    V, _ = make_layout(tmp_path, None, gt=False, subjects=("00032",))
    with caplog.at_level(logging.INFO):
        ds = Dataset(tmp_path)
        assert ds.units == "mm"
    assert "inferred 'mm'" in caplog.text
    assert ds.kind == "buff" and ds.fps == 60 and ds.gender("00032") == "male"
    assert ds.model_name("00032") == "male" and ds.model_name("99999") == "neutral"
    seq = ds.sequences()[0]
    assert seq.gt_body(1) is None and seq.gt_labels(1) is None
    assert seq.markers() is None and seq.init_joints() is None and ds.minimal_body("00032") is None
    assert np.allclose(seq.load_scan(1).points, (V + 1) / 1000)


def test_explicit_units_override(tmp_path, make_layout):
    make_layout(tmp_path, {"units": "mm"}, gt=False, subjects=("a",), names=("minimal_walk",))
    ds = Dataset(tmp_path, units="mm", kind="synthetic_inria", fps=30)
    assert ds.kind == "synthetic_inria" and ds.fps == 30
    seq = ds.sequences()[0]
    assert (seq.garment, seq.action) == ("minimal", "walk")


def test_single_sequence_folder(tmp_path, make_layout):
    make_layout(tmp_path, {"kind": "inria", "units": "mm", "fps": 30})
    folder = tmp_path / "sequences" / "00096" / "shortshort_hips"
    ds = Dataset(folder)
    assert ds.kind == "inria" and ds.subjects == ["00096"]
    assert [s.name for s in ds.sequences()] == ["shortshort_hips"]
    seq = open_sequence(folder)
    assert seq.subject == "00096" and seq.fps == 30 and seq.gt_labels(1) is not None


def test_standalone_sequence_folder(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(12, 16)
    folder = tmp_path / "capture" / "shortlong_dance"
    for f in (10, 12):
        write_ply(folder / f"shortlong_dance.{f:06d}.ply", V, F)
    seq = open_sequence(folder)
    assert seq.subject == "capture" and seq.frames == [10, 12] and seq.units == "mm"
    assert seq.gt_body(10) is None and seq.markers() is None


def test_frames_every(tmp_path, make_layout):
    make_layout(tmp_path, {"units": "mm", "fps": 60}, frames=range(5, 65), gt=False, subjects=("s",),
                names=("a_b",))
    seq = Dataset(tmp_path).sequences()[0]
    assert seq.frames_every(1 / 3) == [5, 25, 45]
    assert seq.frames_every(1 / 60) == seq.frames


def test_split_sequence_name():
    assert split_sequence_name("shortlong_tilt_twist_left") == ("shortlong", "tilt_twist_left")
    assert split_sequence_name("weird") == ("weird", "")


def test_bad_layouts(tmp_path):
    with pytest.raises(UnderclothError, match="no such dataset folder"):
        Dataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UnderclothError, match="not a dataset"):
        Dataset(tmp_path / "empty")
    root = tmp_path / "r"
    (root / "sequences" / "s1" / "a_b").mkdir(parents=True)
    ds = Dataset(root)
    with pytest.raises(UnderclothError, match="a_b: the sequence folder has no frames"):
        ds.sequences()
    with pytest.raises(UnderclothError, match="no such subject"):
        ds.sequence_names("s2")
    with pytest.raises(UnderclothError, match="no such sequence folder"):
        ds.sequence("s1", "c_d")
    (root / "sequences" / "s1" / "a_b").rmdir()
    with pytest.raises(UnderclothError, match="no sequences found"):
        ds.sequences()


@pytest.mark.parametrize("meta, message", [
    ({"units": "inches"}, "key 'units'"),
    ({"fps": -1}, "key 'fps'"),
    ({"subjects": {"a": {"gender": "x"}}}, "subjects.a.gender"),
    ({"subjects": ["a"]}, "key 'subjects'"),
])
def test_bad_dataset_json(tmp_path, meta, message, make_layout):
    make_layout(tmp_path, meta, gt=False, subjects=("a",), names=("a_b",))
    with pytest.raises(UnderclothError, match=message) as err:
        Dataset(tmp_path)
    assert "dataset.json" in str(err.value)


def test_broken_files_name_the_file(tmp_path, make_layout):
    make_layout(tmp_path, {"kind": "buff", "units": "mm"}, subjects=("a",), names=("a_b",))
    seq = Dataset(tmp_path).sequences()[0]
    g = tmp_path / "ground_truth" / "a" / "a_b"
    np.save(g / "labels.000001.npy", np.zeros((3, 2)))
    with pytest.raises(UnderclothError, match="labels.000001.npy: expected a 1-D integer"):
        seq.gt_labels(1)
    write_npz(g / "markers.npz", positions=np.zeros((2, 2, 3)), names=np.array(["A", "B"]))
    with pytest.raises(UnderclothError, match="markers.npz: 2 rows but the sequence has 3 frames"):
        seq.markers()
    write_npz(seq.path / "init_joints.npz", positions=np.zeros((3, 17, 3)))
    with pytest.raises(UnderclothError, match="init_joints.npz: 'positions' must be"):
        seq.init_joints()
    (seq.path / "a_b.000002.ply").write_bytes(b"")
    with pytest.raises(UnderclothError, match="a_b.000002.ply: the file is empty"):
        seq.load_scan(2)
    (tmp_path / "dataset.json").write_text("{kind: buff")
    with pytest.raises(UnderclothError, match="dataset.json: not valid JSON"):
        Dataset(tmp_path)


def test_duplicate_frame_files(tmp_path, person_mesh_mm):
    V, F = person_mesh_mm(12, 16)
    folder = tmp_path / "x" / "a_b"
    write_ply(folder / "a_b.000001.ply", V, F)
    write_ply(folder / "a_b.000001.obj", V, F)
    with pytest.raises(UnderclothError, match="appears twice"):
        open_sequence(folder)
