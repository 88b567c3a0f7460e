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
    assert "exists and is not a folder; give --out" in capsys.readouterr().err
    assert main(["synth", "--out", str(existing / "below"), "--frames", "1", "--resolution", "2000"]) == 2
    err = capsys.readouterr().err
    assert "cannot write there" in err and "Traceback" not in err
    assert existing.read_text() == "x"
