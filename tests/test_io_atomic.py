"""Atomic writes reach the disk before they take the final name: the file is flushed before the
rename and its folder after it, and a failed write leaves neither the target nor a temporary file."""

import os

import numpy as np
import pytest

from toolkit import io_atomic


def test_flush_before_rename_then_folder(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("replace", str(b))), real_replace(a, b)))
    target = tmp_path / "sub" / "arrays.npz"
    io_atomic.write_npz(target, a=np.arange(3))
    assert [e[0] for e in events] == ["fsync", "replace", "fsync"]
    assert events[0][1].endswith(".part") and events[1][1] == str(target) and events[2][1] == str(target.parent)
    with np.load(target) as z:
        assert z["a"].tolist() == [0, 1, 2]


def test_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "run.json"
    with pytest.raises(TypeError):
        io_atomic.write_json(target, {"bad": object()})
    assert list(tmp_path.iterdir()) == []
