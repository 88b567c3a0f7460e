"""eval.layout and eval.buff on a small synthetic layout: ground truth plus perturbed copies as methods."""

import csv
import io
import json

import numpy as np
import pytest

from eval.buff import buff_table, evaluate_buff, table_csv, table_markdown
from eval.layout import discover_methods, parse_results_arg, select_methods
from toolkit.datasets import Dataset
from toolkit.errors import UnderclothError
from toolkit.geometry import vertex_normals
from toolkit.results import frame_name
from toolkit.scan import write_ply



def test_results_arg():
    assert parse_results_arg("allcloth=/tmp/x")[0] == "allcloth"
    assert parse_results_arg("/tmp/a=b") == (None, parse_results_arg("/tmp/a=b")[1])


def test_discover_select_and_order(tmp_path, buff_layout):
    _, out = buff_layout.write(tmp_path, {"detailed": 2.0, "naive": 5.0, "mine": 1.0})
    names = [m.name for m in discover_methods(out)]
    assert names == ["naive", "mine", "detailed"]
    labelled = discover_methods(out, "allcloth")
    assert [m.name for m in labelled] == ["allcloth/naive", "allcloth/mine", "allcloth/detailed"]
    chosen = select_methods(discover_methods(out) + labelled, ["allcloth/det*", "detailed"])
    assert [m.name for m in chosen] == ["allcloth/detailed", "detailed"]
    assert [m.name for m in select_methods(discover_methods(out), ["det*", "detailed"])] == ["detailed"]
    with pytest.raises(UnderclothError, match="nosuch"):
        select_methods(discover_methods(out), ["nosuch"])
    with pytest.raises(UnderclothError, match="results folder not found"):
        discover_methods(tmp_path / "missing")


def test_table_shows_the_offsets(tmp_path, buff_layout):
    root, out = buff_layout.write(tmp_path)
    res = evaluate_buff(Dataset(root), discover_methods(out), progress=False)
    assert len(res.sequences) == len(buff_layout.subjects) * len(buff_layout.seqs) * 2
    table = buff_table(res, subjects=list(buff_layout.subjects), garments=["shortlong", "shortshort"],
                       actions=["tilt_twist_left", "hips"])
    assert list(table.blocks) == ["tilt_twist_left", "hips"]
    assert table.columns[:2] == [("shortlong", "00096"), ("shortlong", "00005")]
    assert table.average("hips", "detailed") == pytest.approx(2.0, abs=0.01)
    assert table.average("hips", "naive") == pytest.approx(5.0, abs=0.02)
    assert np.isnan(table.blocks["tilt_twist_left"]["detailed"][2])
    md = table_markdown(table, {"shortlong": "t-shirt, long pants", "shortshort": "soccer outfit"})
    assert "| cloth style | t-shirt, long pants |  | soccer outfit |" in md
    assert "| **tilt twist left** | **00096** | **00005** |" in md
    detailed_row = next(line for line in md.splitlines() if line.startswith("| detailed | 2.00 | 2.00 | 2.00"))
    assert detailed_row.endswith("| 2.00 |")
    assert "no result" in md
    rows = list(csv.DictReader(io.StringIO(table_csv(table))))
    assert {r["method"] for r in rows} == {"naive", "detailed"}
    assert float(next(r for r in rows if r["method"] == "naive" and r["motion"] == "hips")["average"]) == \
        pytest.approx(5.0, abs=0.02)


def test_metre_units_give_the_same_numbers(tmp_path, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 3.0}, units="m")
    res = evaluate_buff(Dataset(root), discover_methods(out), progress=False)
    assert res.sequences[0].mean() == pytest.approx(3.0, abs=0.01)
    assert res.sequences[0].mean("symmetric") == pytest.approx(3.0, abs=0.01)


def test_missing_frames_and_sequences_without_ground_truth_are_reported(tmp_path, sphere, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 2.0})
    (out / buff_layout.subjects[0] / buff_layout.seqs[0] / "detailed" / frame_name(buff_layout.seqs[0], buff_layout.frames[1])).unlink()
    V, F = sphere(0.1, 10)
    write_ply(out / "00777" / "shortlong_hips" / "detailed" / frame_name("shortlong_hips", 1), V * 1000, F)
    res = evaluate_buff(Dataset(root), discover_methods(out), progress=False)
    rec = next(r for r in res.sequences if (r.subject, r.seq) == (buff_layout.subjects[0], buff_layout.seqs[0]))
    assert rec.missing == [buff_layout.frames[1]]
    assert np.isnan(rec.frame_values()[1]) and rec.mean() == pytest.approx(2.0, abs=0.01)
    assert res.no_ground_truth == [("00777", "shortlong_hips")]
    d = rec.as_dict()
    assert d["missing_frames"] == [buff_layout.frames[1]] and d["per_frame"][1] is None


def test_unposed_errors_from_vertex_transforms_against_the_minimal_body(tmp_path, sphere, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 2.0})
    folder = out / buff_layout.subjects[0] / buff_layout.seqs[0] / "detailed"
    V, F = sphere(0.1, 30)
    n = len(V)
    write_ply(root / "ground_truth" / buff_layout.subjects[0] / f"{buff_layout.subjects[0]}_minimal.ply", V * 1000, F)
    for f in buff_layout.frames:
        T = np.zeros((n, 3, 4))
        T[:, :, :3] = np.eye(3)
        T[:, :, 3] = buff_layout.frame_offset(f)
        np.savez(folder / frame_name(buff_layout.seqs[0], f, "npz"), vertex_transforms=T)
    res = evaluate_buff(Dataset(root), discover_methods(out), progress=False)
    rec = next(r for r in res.sequences if (r.subject, r.seq) == (buff_layout.subjects[0], buff_layout.seqs[0]))
    assert rec.mean(unposed=True) == pytest.approx(2.0, abs=0.01)
    other = next(r for r in res.sequences if (r.subject, r.seq) != (buff_layout.subjects[0], buff_layout.seqs[0]))
    assert all(u is None for u in other.unposed)


def test_body_without_faces_is_a_clear_error(tmp_path, sphere, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 2.0})
    V, _ = sphere(0.1, 30)
    write_ply(out / buff_layout.subjects[0] / buff_layout.seqs[0] / "detailed" / frame_name(buff_layout.seqs[0], buff_layout.frames[0]), V * 1000)
    with pytest.raises(UnderclothError, match="faces"):
        evaluate_buff(Dataset(root), discover_methods(out), progress=False)


def test_unposed_errors_from_frame_fits_and_the_runs_model(tmp_path):
    """GT posed one way with its own transforms; the estimate is the template pushed out 2 mm, posed another
    way and saved as a frame fit (pose, trans, beta, T_Est): unposed it is exactly the rest-pose offset."""
    from eval.metrics import surface_error
    from toolkit.body import load_model
    from toolkit.body.lbs import pose_body

    model = load_model("test")
    seq, frame = "shortlong_hips", 1
    root, out = tmp_path / "data", tmp_path / "out"
    root.mkdir()
    (root / "dataset.json").write_text(json.dumps({"kind": "buff", "units": "mm", "subjects": {"s": {}}}))
    pose_gt, pose_est = np.zeros((24, 3)), np.zeros((24, 3))
    pose_gt[18, 1], pose_est[18, 1], pose_est[0, 1] = 1.0, 0.5, 0.2
    gt = pose_body(model, pose_gt, np.array([0.0, 0.9, 0.0]))
    template = model.v_template + 0.002 * vertex_normals(model.v_template, model.f)
    est = pose_body(model, pose_est, np.array([0.01, 0.9, 0.0]), beta=np.zeros(10), template=template)
    for d in (root / "sequences" / "s" / seq, root / "ground_truth" / "s" / seq):
        write_ply(d / frame_name(seq, frame), gt.vertices * 1000, model.f)
    np.savez(root / "ground_truth" / "s" / seq / frame_name(seq, frame, "npz"), vertex_transforms=gt.vertex_transforms)
    det = out / "s" / seq / "detailed"
    write_ply(det / frame_name(seq, frame), est.vertices * 1000, model.f)
    np.savez(det / frame_name(seq, frame, "npz"), pose=pose_est, trans=np.array([0.01, 0.9, 0.0]),
             beta=np.zeros(10), T_Est=template)
    (out / "s" / seq / "run.json").write_text(json.dumps({"model": "test", "timings": {}}))
    rec = evaluate_buff(Dataset(root), discover_methods(out), progress=False).sequences[0]
    expected = surface_error(model.v_template, model.f, template, model.f)
    assert rec.mean() > 5.0
    assert rec.mean(unposed=True) == pytest.approx(expected.forward.mean, abs=1e-4)
    assert rec.mean("reverse", unposed=True) == pytest.approx(expected.reverse.mean, abs=1e-4)
