"""What a new user sees when a command is given something wrong: one line naming the problem and the fix."""

from toolkit.cli import main


def test_misspelt_model_name_gets_a_suggestion(capsys):
    assert main(["model", "info", "femal"]) == 2
    err = capsys.readouterr().err
    assert "did you mean female?" in err and "Traceback" not in err
    assert main(["model", "info", "/nowhere/femal.npz"]) == 2
    assert "did you mean" not in capsys.readouterr().err, "a path is not a misspelt name"
