"""What the commands print, run as a user runs them (a subprocess with its own stderr): warnings only by
default, INFO with -v from this process and its worker processes, log lines never inside a progress bar;
one summary at the end (each stage's time or that it was reused, the folders, eval's table and reports)."""

import os
import re
import subprocess
import sys

import pytest


pytestmark = pytest.mark.slow

SEQ = "shortlong_hips"


@pytest.fixture(scope="module")
def dataset(small_buff):
    return small_buff(4)


def undercloth(*args) -> subprocess.CompletedProcess:
    """`undercloth ARGS` in a new process: its exit code, stdout and stderr."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.run([sys.executable, "-m", "toolkit.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return proc


def log_lines(stderr: str) -> list[str]:
    """The lines of stderr as a terminal leaves them: what follows the last carriage return of each."""
    return [line.split("\r")[-1] for line in stderr.split("\n") if line.split("\r")[-1].strip()]


@pytest.fixture(scope="module")
def fit_run(dataset, tmp_path_factory):
    """A fit with two worker processes (keys 1, 3; the chunks fill frames 2 and 4 in the workers)."""
    out = tmp_path_factory.mktemp("fit")
    return out, undercloth("fit", dataset, "--out", out, "--model", "test", "--workers", 2, "--chunk", 2)


def test_quiet_by_default(fit_run):
    _, proc = fit_run
    assert "INFO" not in proc.stderr and "DEBUG" not in proc.stderr
    assert "Traceback" not in proc.stderr and "warning" not in proc.stderr.lower()


def test_verbose_logs_info_of_the_workers_above_the_bars(dataset, tmp_path):
    proc = undercloth("-v", "fit", dataset, "--out", tmp_path, "--model", "test", "--workers", 2, "--chunk", 2)
    lines = log_lines(proc.stderr)
    for frame in (2, 4):  # cleaned in a worker process of the pool
        assert any(line.startswith("INFO toolkit.scan.clean: ") and f"{SEQ}.{frame:06d}.ply: cleaned" in line
                   for line in lines), proc.stderr
    info = [line for line in proc.stderr.split("\n") if "INFO" in line]
    assert info and all(line.split("\r")[-1].startswith("INFO ") for line in info), "a log line inside a bar"
    assert "DEBUG" not in proc.stderr


def test_fit_ends_with_its_stages_and_folder_then_says_what_it_reused(dataset, fit_run):
    out, proc = fit_run
    head, folder = proc.stdout.splitlines()[:2]
    assert re.fullmatch(rf"00001/{SEQ}: 4 frames in [0-9.]+ s: registration [0-9.]+ s, segmentation [0-9.]+ s, "
                        r"fusion [0-9.]+ s, refinement [0-9.]+ s", head), proc.stdout
    assert folder == f"  results: {out / '00001' / SEQ}" and proc.stdout.splitlines()[-1] == f"results: {out}"
    again = undercloth("fit", dataset, "--out", out, "--model", "test", "--workers", 2, "--chunk", 2).stdout
    assert re.fullmatch(rf"00001/{SEQ}: 4 frames in [0-9.]+ s: registration, segmentation, fusion and refinement "
                        "reused from an earlier run", again.splitlines()[0]), again


def test_eval_prints_its_table_and_reports(dataset, fit_run):
    out, _ = fit_run
    lines = undercloth("eval", out, "--gt", dataset, "--out", out / "report", "--no-heatmaps").stdout.splitlines()
    assert lines[0] == "body surface error, ground truth to estimate (mm):"
    assert any(re.fullmatch(r"\| detailed \| [0-9.]+ \| [0-9.]+ \|", line) for line in lines), lines
    assert f"report:   {out / 'report' / 'report.md'}" in lines
    assert f"          {out / 'report' / 'report.html'} (with a 3D viewer)" in lines
    assert f"pictures: {out / 'report' / 'plots'}" in lines
