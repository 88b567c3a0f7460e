"""The command line at its edges: --out that cannot be written (checked before any work), a closed
pipe, non-finite numbers; one line on stderr, never a traceback."""

import os
import subprocess
import sys

import pytest

from toolkit.cli import main


def _synth(out, capsys):
    rc = main(["synth", "--out", str(out), "--frames", "1", "--resolution", "2000"])
    return rc, capsys.readouterr().err


def test_out_naming_a_file_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "results.txt"
    target.write_text("keep me")
    rc, err = _synth(target, capsys)
    assert rc == 2 and "is a file, not a folder" in err and str(target) in err
    assert target.read_text() == "keep me"
    rc, err = _synth(target / "below", capsys)
    assert rc == 2 and str(target) in err and "Traceback" not in err


def test_unwritable_out_is_a_clear_error(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    target = locked / "out"
    if os.access(locked, os.W_OK):  # root ignores the mode: use sysfs, where the kernel refuses new folders
        if not os.path.isdir("/sys/kernel"):
            pytest.skip("no folder this user cannot write")
        target = "/sys/undercloth-out"
    try:
        rc, err = _synth(target, capsys)
    finally:
        locked.chmod(0o700)
    assert rc == 2 and str(target) in err and "Traceback" not in err
    assert "denied" in err or "not permitted" in err


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "abc"])
def test_non_finite_numbers_on_the_command_line(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as info:
        main(["synth", "--out", str(tmp_path / "d"), f"--seconds={value}"])
    assert info.value.code == 2 and "expected a finite number" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_closed_pipe_is_quiet(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-m", "toolkit.cli", "model", "info", "test"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    proc.stdout.close()  # the reader is gone before anything is written, as with `| head` on a long output
    err = proc.stderr.read().decode()
    assert proc.wait() == 141 and err == ""
