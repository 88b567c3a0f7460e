"""Progress bars count frames: tasks tick after each frame, in this process, in worker processes, and a task
that never ticks still moves the bar by its size when it ends."""

import time

import pytest

from toolkit import executor


class FakeBar:
    """Records what a tqdm bar is told."""

    made = []

    def __init__(self, total, desc, unit, leave):
        self.total, self.unit, self.updates = total, unit, []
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
