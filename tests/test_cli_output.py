"""What the commands print, run as a user runs them (a subprocess with its own stderr): warnings only by
default, INFO with -v from this process and its worker processes, log lines never inside a progress bar."""

import os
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
