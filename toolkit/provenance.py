"""What made a sequence's results, and one run at a time in a results folder.

Each stage of `undercloth fit` has a key: a hash of everything that decides its outputs.

    registration  the resolved data spec, the body model file (name, size, mtime), the frame selection
                  and chunking (frames warm-start from the previous one), each selected scan's size and
                  mtime, the initial joints file
    segmentation  the registration key and --all-cloth
    fusion        the segmentation key and the fusion point budget
    refinement    the fusion key

The keys are recorded in `<sequence results>/provenance.json` when a stage starts. Finished outputs
are reused only under the key that made them: a stage whose recorded key differs from this run's (or
whose outputs carry no record) is stale, and its outputs and those of every later stage are removed
and redone. `run_lock` keeps a second run out of a results folder while one writes there.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import socket
from contextlib import contextmanager
from pathlib import Path

from toolkit.errors import UnderclothError
from toolkit.io_atomic import write_json

log = logging.getLogger(__name__)

STAGES = ("registration", "segmentation", "fusion", "refinement")
RECORD = "provenance.json"
LOCK = ".lock"


def digest(obj) -> str:
    """A short stable hash of a JSON-like object (dict key order does not matter)."""
    text = json.dumps(obj, sort_keys=True, default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_stamp(path: str | Path | None) -> list | None:
    """[name, size, mtime in ns] of a file, None when there is none."""
    if path is None or not Path(path).is_file():
        return None
    st = Path(path).stat()
    return [Path(path).name, st.st_size, st.st_mtime_ns]


def stage_keys(spec: dict, model: list, frames: list[int], chunk: int, inputs: list, all_cloth: bool,
               fusion_points: int) -> dict[str, str]:
    """The key of each stage (see the module docstring); spec the resolved data spec, model and inputs
    `file_stamp`s (model: of the model file, inputs: of each selected scan, then the joints file)."""
    content = {k: v for k, v in spec.items() if k != "path"}  # where the spec file lies does not matter
    keys = {"registration": digest({"spec": content, "model": model, "frames": frames, "chunk": chunk,
                                    "inputs": inputs})}
    keys["segmentation"] = digest({"after": keys["registration"], "all_cloth": all_cloth})
    keys["fusion"] = digest({"after": keys["segmentation"], "fusion_points": fusion_points})
    keys["refinement"] = digest({"after": keys["fusion"]})
    return keys


def prepare_stage(folder: Path, stage: str, keys: dict[str, str], outputs: dict[str, list[Path]]) -> bool:
    """Before `stage` runs in a sequence's results `folder`: if its recorded key is not this run's, remove
    the outputs (`outputs[stage]`: folders and files) of it and of every later stage; then record this
    run's key. Returns whether anything was removed."""
    record = _read_record(folder)
    stale = record.get(stage) != keys[stage] and any(p.exists() for p in outputs[stage])
    if stale:
        later = STAGES[STAGES.index(stage):]
        log.warning("%s: results of the %s stage were made with other settings; redoing %s", folder, stage,
                    ", ".join(later))
        for name in later:
            for path in outputs[name]:
                shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
            record.pop(name, None)
    write_json(folder / RECORD, {"stages": {**record, stage: keys[stage]}})
    return stale


def _read_record(folder: Path) -> dict:
    try:
        return json.loads((folder / RECORD).read_text()).get("stages", {})
    except (OSError, ValueError, AttributeError):  # none yet, or damaged: nothing is known about the outputs
        return {}


@contextmanager
def run_lock(folder: Path):
    """Hold `<folder>/.lock` (pid@host) while a run writes to folder. A second run stops with an error
    naming the first; a lock left by a process of this machine that has ended is taken over, and the
    unfinished temporary files (`.*.part`) such a killed run left are removed."""
    folder.mkdir(parents=True, exist_ok=True)
    lock, me = folder / LOCK, f"{os.getpid()}@{socket.gethostname()}"
    while True:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _lock_holder(lock)
            if holder is None:
                continue  # released meanwhile
            pid, host = holder
            if host != socket.gethostname() or _alive(pid):
                raise UnderclothError(
                    f"{folder}: another undercloth run (pid {pid} on {host}) is writing these results; wait for "
                    f"it to finish, use another --out, or delete {lock} if that run is gone") from None
            log.warning("%s: taking over the lock of an ended run (pid %d)", folder, pid)
            lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(me)
        break
    for part in folder.rglob(".*.part"):  # no run writes here but this one
        part.unlink(missing_ok=True)
    try:
        yield
    finally:
        if _lock_holder(lock) == (os.getpid(), socket.gethostname()):
            lock.unlink(missing_ok=True)


def _lock_holder(lock: Path) -> tuple[int, str] | None:
    """(pid, host) written in a lock file; None when it has gone; a damaged one counts as ended here."""
    try:
        pid, _, host = lock.read_text().partition("@")
        return int(pid), host
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return -1, socket.gethostname()


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True
