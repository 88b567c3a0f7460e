"""Stage keys, stale outputs and the results-folder lock."""

import multiprocessing
import os
import socket
import subprocess
import sys
import time

import pytest

from toolkit.errors import UnderclothError
from toolkit.provenance import LOCK, STAGES, made_from, prepare_stage, run_lock, stage_keys

BASE = dict(spec={"weights": {"fit": 1.0}, "path": "/a/buff.yaml"}, model=["test.npz", 10, 1], frames=[1, 2],
            chunk=10, inputs=[["s.000001.ply", 5, 7]], all_cloth=False, fusion_points=1000)


MAIN = ["segmentation", "fusion", "refinement"]
ABLATION = ["all_cloth/fusion", "all_cloth/refinement"]


@pytest.mark.parametrize("change, changed", [
    (dict(spec={"weights": {"fit": 2.0}, "path": "/a/buff.yaml"}), ["registration", *MAIN, *ABLATION]),
    (dict(model=["female.npz", 10, 1]), ["registration", *MAIN, *ABLATION]),
    (dict(frames=[1, 3]), ["registration", *MAIN, *ABLATION]),
    (dict(chunk=5), ["registration", *MAIN, *ABLATION]),
    (dict(inputs=[["s.000001.ply", 5, 8]]), ["registration", *MAIN, *ABLATION]),
    (dict(all_cloth=True), MAIN),  # the ablation is all cloth whatever the main run's labels
    (dict(fusion_points=2000), ["fusion", "refinement", *ABLATION]),
    (dict(spec={"weights": {"fit": 1.0}, "path": "/elsewhere/buff.yaml"}), []),
])
def test_each_setting_changes_the_stages_it_decides(change, changed):
    before, after = stage_keys(**BASE), stage_keys(**{**BASE, **change})
    assert list(before) == list(STAGES)
    assert [s for s in before if before[s] != after[s]] == changed


def test_what_each_stage_is_made_from():
    assert made_from("registration") == list(STAGES)
    assert made_from("segmentation") == MAIN and made_from("fusion") == ["fusion", "refinement"]
    assert made_from("all_cloth/fusion") == ABLATION and made_from("all_cloth/refinement") == ABLATION[1:]


def _outputs(folder):
    names = {"registration": ["registration"], "segmentation": ["labels"], "fusion": ["fusion"],
             "refinement": ["detailed"], "all_cloth/fusion": ["all_cloth/fusion"],
             "all_cloth/refinement": ["all_cloth/detailed"]}
    return {stage: [folder / n for n in folders] for stage, folders in names.items()}


def test_stale_stage_removes_its_outputs_and_later_ones(tmp_path):
    outputs = _outputs(tmp_path)
    for paths in outputs.values():
        paths[0].mkdir(parents=True)
        (paths[0] / "x.npz").write_bytes(b"old")
    keys = stage_keys(**BASE)
    assert prepare_stage(tmp_path, "registration", keys, outputs)  # no record: outputs of unknown settings
    assert not any(p.exists() for paths in outputs.values() for p in paths)
    for stage in keys:  # a run: each stage is prepared, then writes its outputs
        assert not prepare_stage(tmp_path, stage, keys, outputs)
        outputs[stage][0].mkdir(parents=True)
    for stage in keys:  # the same settings again: every output is kept
        assert not prepare_stage(tmp_path, stage, keys, outputs)
    other = stage_keys(**{**BASE, "all_cloth": True})
    assert not prepare_stage(tmp_path, "registration", other, outputs)
    assert prepare_stage(tmp_path, "segmentation", other, outputs)
    assert outputs["registration"][0].exists() and not outputs["refinement"][0].exists()
    assert outputs["all_cloth/refinement"][0].exists(), "the ablation is not made from the segmentation"
    assert prepare_stage(tmp_path, "registration", stage_keys(**{**BASE, "frames": [1]}), outputs)
    assert not outputs["all_cloth/refinement"][0].exists(), "but from the registrations"


def test_second_run_is_refused_and_an_ended_ones_lock_taken_over(tmp_path):
    with run_lock(tmp_path):
        assert (tmp_path / LOCK).read_text() == f"{os.getpid()}@{socket.gethostname()}"
        with pytest.raises(UnderclothError, match=f"pid {os.getpid()}.*another --out"):
            with run_lock(tmp_path):
                pass
    assert not (tmp_path / LOCK).exists()
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / LOCK).write_text(f"{ended.stdout.strip()}@{socket.gethostname()}")
    with run_lock(tmp_path):
        assert (tmp_path / LOCK).read_text().startswith(f"{os.getpid()}@")
    (tmp_path / LOCK).write_text("123@another-machine")
    with pytest.raises(UnderclothError, match="another-machine"):
        with run_lock(tmp_path):
            pass


def _take_lock(folder, start, inside, outcomes):
    """Race for folder's lock once start opens; inside the lock, an exclusive marker file (FileExistsError
    when another racer holds the lock too)."""
    start.wait()
    try:
        with run_lock(folder):
            os.close(os.open(inside, os.O_CREAT | os.O_EXCL))
            time.sleep(0.2)
            os.unlink(inside)
        outcomes.put("held")
    except UnderclothError as exc:
        outcomes.put("refused" if "another undercloth run" in str(exc) else str(exc))
    except FileExistsError:
        outcomes.put("both held it")


@pytest.mark.parametrize("left", ["ended run", "damaged"])
def test_runs_taking_over_one_dead_lock_at_once_hold_it_one_at_a_time(tmp_path, left):
    ctx = multiprocessing.get_context("fork")
    racers, rounds = 6, 4
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    for k in range(rounds):
        (tmp_path / LOCK).write_bytes(f"{ended.stdout.strip()}@{socket.gethostname()}".encode()
                                      if left == "ended run" else b"\xff\x00garbage")
        start, outcomes = ctx.Barrier(racers), ctx.Queue()
        procs = [ctx.Process(target=_take_lock, args=(tmp_path, start, tmp_path / "inside", outcomes))
                 for _ in range(racers)]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        got = sorted(outcomes.get() for _ in procs)
        assert "held" in got and set(got) <= {"held", "refused"}, f"round {k}: {got}"
        assert not (tmp_path / LOCK).exists()
