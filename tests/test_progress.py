"""Progress bars count frames: tasks tick after each frame, in this process, in worker processes, and a task
that never ticks still moves the bar by its size when it ends; every stage of a fit ticks per frame."""

import time

import pytest

from toolkit import executor
from toolkit.datasets import Dataset, SequenceRef
from toolkit.pipeline import FitOptions, fit_path, run_baselines
from toolkit.results import ResultsLayout
from toolkit.tracking import _refit_rounds


class FakeBar:
    """Records what a tqdm bar is told."""

    made = []

    def __init__(self, total, desc, unit, leave):
        self.total, self.desc, self.unit, self.updates = total, desc, unit, []
        FakeBar.made.append(self)

    def update(self, n):
        self.updates.append(n)

    def close(self):
        pass


def _frames(n, ticking):
    for _ in range(n):
        if ticking:
            executor.tick()
    time.sleep(0.3)
    return n


@pytest.mark.parametrize("workers", [1, 2])
def test_bar_moves_per_frame_within_tasks(monkeypatch, workers):
    monkeypatch.setattr(executor, "tqdm", FakeBar)
    FakeBar.made.clear()
    items = [(3, True), (2, True), (4, False)]
    out = executor.run_tasks(_frames, items, workers=workers, desc="registration", sizes=[3, 2, 4], unit="frame")
    assert out == [3, 2, 4]
    (bar,) = FakeBar.made
    assert bar.total == 9 and bar.unit == "frame" and sum(bar.updates) == 9
    assert bar.updates.count(1) >= 5, "the two ticking tasks moved the bar one frame at a time"
    assert 4 in bar.updates, "the task that never ticks moves it by its size at its end"


@pytest.fixture(scope="module")
def dataset(small_buff):
    return small_buff(9)


@pytest.mark.slow
def test_every_stage_of_a_fit_moves_its_bar_per_frame(monkeypatch, dataset, tmp_path):
    monkeypatch.setattr(executor, "tqdm", FakeBar)
    FakeBar.made.clear()
    # frames 1 3 5 7 9 in chunks of 2: keys 1, 5, 9 with bridge frames 2 and 6, chunks filled with 3 and 7
    run = fit_path(dataset, tmp_path, FitOptions(model="test", frames="0:9:2", chunk=2))[0]
    run_baselines(tmp_path, ("naive",))
    bars = {bar.desc: bar for bar in FakeBar.made}
    expected = {"key frames": 5, "registration": 2, "segmentation": 5, "refinement": 5, "naive": 5}
    for desc, frames in expected.items():
        bar = bars[desc]
        assert bar.unit == "frame" and bar.total == frames, desc
        assert bar.updates.count(1) == frames and sum(bar.updates) == frames, f"{desc}: one tick per frame"
    # a bad frame between two good ones is re-fitted forward and backward: two fits, two ticks
    frames = run["registered"]
    per_frame = {int(f): q for f, q in run["tracking"]["per_frame"].items()}
    per_frame[frames[2]] = {**per_frame[frames[2]], "score": 100 * per_frame[frames[2]]["score"] + 1}
    seq = Dataset(dataset).sequence("00001", "shortlong_hips")
    _refit_rounds(SequenceRef.of(seq), frames, per_frame, {}, ResultsLayout.of(tmp_path, "00001", seq.name), "test",
                  {**seq.dataset.spec["tracking"], "refit_rounds": 1}, dict(workers=1, scheduler="local"))
    bar = FakeBar.made[-1]
    assert bar.desc == "re-fit" and bar.total == 2 and bar.updates.count(1) == 2
