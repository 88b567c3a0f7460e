"""`undercloth eval` end to end on small synthetic layouts: the report folder and its numbers."""

import csv
import json

import pytest

from toolkit.cli import main


def test_eval_buff_report(tmp_path, capsys, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 2.0, "naive": 5.0})
    _, allcloth = buff_layout.write(tmp_path / "ac", {"detailed": 3.0})
    for k, s in enumerate(buff_layout.subjects):
        (out / s / buff_layout.seqs[0] / "run.json").write_text(json.dumps(
            {"timings": {"segment": 1.5, "fit": 4.0}, "tracking": {"bad_frames": [7, 8] if k == 0 else []},
             "downgrades": {"000004": {"file": "x.000004.ply", "problem": "no vertex colours",
                                       "done": "every point labelled cloth"}} if k == 1 else {}}))
    rep = tmp_path / "report"
    assert main(["eval", str(out), f"allcloth={allcloth}", "--gt", str(root), "--out", str(rep)]) == 0
    assert str(rep / "report.md") in capsys.readouterr().out
    md = (rep / "report.md").read_text()
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in md.splitlines() if line.startswith("| ")}
    for name, offset in (("detailed", 2.0), ("naive", 5.0), ("allcloth/detailed", 3.0)):
        assert [float(v) for v in rows[name]] == pytest.approx([offset] * len(rows[name]), abs=0.015)
    assert md.index("| naive |") < md.index("| allcloth/detailed |") < md.index("| detailed |")
    assert "## Timings per stage (s)" in md and "| 1.5 | 4.0 | 5.5 |" in md
    assert f"{out.name} {buff_layout.subjects[0]}/{buff_layout.seqs[0]}: frames 7, 8" in md
    assert md.count(": frames ") == 1
    assert md.count("## Frames segmented without the colours their data kind has") == 1
    assert (f"{out.name} {buff_layout.subjects[1]}/{buff_layout.seqs[0]} frame 4: no vertex colours; every point "
            "labelled cloth") in md
    assert "## Machine and versions" in md
    table = list(csv.DictReader((rep / "buff_table_forward.csv").open()))
    assert {r["method"] for r in table} == {"naive", "allcloth/detailed", "detailed"}
    doc = json.loads((rep / "results.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc["methods"] == ["naive", "allcloth/detailed", "detailed"]
    seq = next(s for s in doc["buff"]["sequences"] if s["method"] == "naive")
    assert seq["summary"]["forward"]["mean"] == pytest.approx(5.0, abs=0.02)
    assert len(seq["per_frame"]) == len(buff_layout.frames)
    assert len(doc["timings"]) == len(buff_layout.subjects)
    heat = list((rep / "heatmaps").glob("*.png"))
    assert len(heat) == len(buff_layout.subjects) * len(buff_layout.seqs)
    for image in md.split("](")[1:]:
        assert (rep / image.split(")")[0]).is_file()


def test_eval_method_filter_and_no_heatmaps(tmp_path, buff_layout):
    root, out = buff_layout.write(tmp_path, {"detailed": 2.0, "naive": 5.0})
    rep = tmp_path / "report"
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep), "--methods", "detailed",
                 "--no-heatmaps"]) == 0
    doc = json.loads((rep / "results.json").read_text())
    assert doc["methods"] == ["detailed"]
    assert not (rep / "heatmaps").exists()
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep), "--methods", "nosuch"]) == 2


def test_eval_inria_report(tmp_path, write_inria):
    root, out, _ = write_inria(tmp_path)
    rep = tmp_path / "report"
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep)]) == 0
    md = (rep / "report.md").read_text()
    assert "## INRIA: landmark error (mm)" in md and "## BUFF" not in md
    assert "| detailed | 10.00 | 10.00 | 10.00 |" in md
    assert (rep / "plots" / "landmark_curves.png").is_file()
    doc = json.loads((rep / "results.json").read_text())
    curve = doc["landmark_curves"]["detailed"]
    assert curve["share"][-1] == 1.0


@pytest.mark.slow
def test_eval_on_generated_data(tmp_path, perturbed_copies):
    """The generator's BUFF- and INRIA-like layouts, with ground truth copies as methods, through `undercloth eval`."""
    from toolkit.synth.generate import SynthConfig, generate

    for kind, garments, actions in (("buff", ["shortlong", "shortshort"], ["hips"]), ("inria", ["wide"], ["walk"])):
        root, out, rep = tmp_path / kind, tmp_path / f"out_{kind}", tmp_path / f"report_{kind}"
        generate(SynthConfig(out=root, kind=kind, subjects=1, garments=garments, actions=actions, frames=3,
                             resolution=15000), progress=False)
        perturbed_copies(root, out, {"detailed": 0.0, "fusion": 2.0, "naive": 6.0})
        assert main(["eval", str(out), "--gt", str(root), "--out", str(rep)]) == 0
        doc = json.loads((rep / "results.json").read_text())
        table = doc["buff_tables"]["forward"]["blocks"][actions[0]]
        assert table["detailed"]["average"] == pytest.approx(0.0, abs=1e-3)
        assert 1.8 < table["fusion"]["average"] <= 2.0
        assert table["fusion"]["average"] < table["naive"]["average"] <= 6.0
        assert len(list((rep / "heatmaps").glob("*.png"))) == len(garments)
        parts = doc["buff_tables"]["parts"][garments[0]]
        assert set(parts["fusion"]) == {"head", "hands", "feet", "arms", "legs", "torso", "all"}
        assert all(1.5 < v <= 2.0 for v in parts["fusion"].values()) and parts["detailed"]["hands"] < 1e-3
        assert "By body part" in (rep / "report.md").read_text()
        if kind == "inria":
            marks = {m["method"]: m["mean"] for m in doc["landmarks"]}
            assert marks["detailed"] == pytest.approx(0.0, abs=1e-3)
            assert marks["detailed"] < marks["fusion"] < marks["naive"]


def test_timings_use_the_runs_own_total():
    from eval.report import timings_markdown

    rows = [{"run": "out", "subject": "s", "sequence": "q",
             "timings": {"registration": 2.0, "refinement": 1.0, "total": 3.0, "this_run": 0.5}}]
    md = timings_markdown(rows)
    assert "| registration | refinement | total | this_run |" in md
    assert "| out | s | q | 2.0 | 1.0 | 3.0 | 0.5 |" in md
    assert "| **median** | | | 2.0 | 1.0 | 3.0 | 0.5 |" in md
