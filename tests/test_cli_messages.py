"""What a new user sees when a command is given something wrong: one line naming the problem and the fix."""

from toolkit.cli import main


def test_misspelt_model_name_gets_a_suggestion(capsys):
    assert main(["model", "info", "femal"]) == 2
    err = capsys.readouterr().err
    assert "did you mean female?" in err and "Traceback" not in err
    assert main(["model", "info", "/nowhere/femal.npz"]) == 2
    assert "did you mean" not in capsys.readouterr().err, "a path is not a misspelt name"


def test_synth_out_that_cannot_be_a_folder_fails_before_any_work(tmp_path, capsys):
    existing = tmp_path / "a_file"
    existing.write_text("x")
    assert main(["synth", "--out", str(existing), "--frames", "1", "--resolution", "2000"]) == 2
    assert "is a file, not a folder; give --out" in capsys.readouterr().err
    assert main(["synth", "--out", str(existing / "below"), "--frames", "1", "--resolution", "2000"]) == 2
    err = capsys.readouterr().err
    assert "cannot write there" in err and "Traceback" not in err
    assert existing.read_text() == "x"


def test_eval_warns_only_for_real_gaps(tmp_path, buff_layout, caplog):
    root, out = buff_layout.write(tmp_path)
    subject, seq = buff_layout.subjects[0], buff_layout.seqs[0]
    for method in ("detailed", "naive"):
        (out / subject / seq / method / f"{seq}.000004.ply").unlink()
    rep = tmp_path / "report"
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep), "--no-heatmaps"]) == 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"], "frames no method has were not asked for"
    md = (rep / "report.md").read_text()
    assert "Evaluated on the 2 of 3 ground-truth frames that have results: 3 to 5, every 2." in md
    assert "no body" not in md
    (out / subject / seq / "naive" / f"{seq}.000005.ply").unlink()
    assert main(["eval", str(out), "--gt", str(root), "--out", str(rep), "--no-heatmaps"]) == 0
    assert any("naive: no body for 1 of the 2 frames other methods have" in r.getMessage() for r in caplog.records)
    assert "- naive: no body for 1 of these frames (5)" in (rep / "report.md").read_text()


def test_demo_checks_frames_before_generating_data(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--frames", "0:60:0"]) == 2
    assert "--frames '0:60:0'" in capsys.readouterr().err
    assert not (tmp_path / "demo" / "data").exists()


def test_unknown_subject_or_sequence_lists_those_there_are(tmp_path, buff_layout, capsys):
    root, _ = buff_layout.write(tmp_path)
    out = tmp_path / "fit"
    assert main(["fit", str(root), "--out", str(out), "--subject", "0096"]) == 2
    err = capsys.readouterr().err
    assert "no subject '0096'; did you mean 00096? subjects: 00005, 00096" in err and "Traceback" not in err
    assert main(["fit", str(root), "--out", str(out), "--sequence", "shortlong_hip"]) == 2
    assert ("no sequence 'shortlong_hip'; did you mean shortlong_hips? sequences: shortlong_hips, "
            "shortlong_tilt_twist_left, shortshort_hips") in capsys.readouterr().err
    assert main(["fit", str(root), "--out", str(out), "--subject", "00005", "--sequence", "walk"]) == 2
    err = capsys.readouterr().err
    assert "no sequence 'walk' of subject 00005; sequences: " in err and "did you mean" not in err
    assert not list(out.glob("*/*/registration")), "nothing was fitted"


def test_ablation_of_a_run_that_is_all_cloth_already_is_refused(tmp_path, buff_layout, capsys):
    root, _ = buff_layout.write(tmp_path)
    assert main(["fit", str(root), "--out", str(tmp_path / "fit"), "--all-cloth", "--ablations", "all_cloth"]) == 2
    assert "--ablations all_cloth with --all-cloth: the run is all cloth already" in capsys.readouterr().err
