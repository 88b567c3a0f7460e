"""Atomic file writes: write to a temporary name beside the target, rename when complete."""

from __future__ import annotations

import errno
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from toolkit.errors import UnderclothError

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path in the target's folder; if the block succeeds, flush it to disk and
    rename it to `path`, then flush the folder, so that after a crash or power cut `path` holds
    either its old content or the complete new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        yield Path(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync(path.parent, os.O_DIRECTORY)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _fsync(path, flags: int = 0) -> None:
    """Flush a file's (or folder's) data to the disk; file systems that cannot (EINVAL) are let be."""
    fd = os.open(path, os.O_RDONLY | flags)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno != errno.EINVAL:
            raise
    finally:
        os.close(fd)


def write_json(path: str | Path, obj) -> None:
    """Write `obj` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")


def write_npz(path: str | Path, compressed: bool = True, **arrays) -> None:
    """Write arrays to an npz (compressed unless told otherwise), atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def write_npy(path: str | Path, array: np.ndarray) -> None:
    """Write one array to npy, atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array)


def output_folder(path: str | Path, what: str = "--out") -> Path:
    """Create the output folder `path` if needed and check that files can be written in it, before any long work;
    an existing file there or a folder that cannot be written is an UnderclothError naming `what` to change."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UnderclothError(f"{what} {path}: this is a file, not a folder; give {what} a new or existing folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-check."):
            pass
    except OSError as exc:
        raise UnderclothError(f"{what} {path}: cannot write there ({exc.strerror or exc}); give {what} a folder you "
                              "can write to") from exc
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
