"""What made a sequence's results, and one run at a time in a results folder.

Each stage of `undercloth fit` has a key: a hash of everything that decides its outputs.

    registration  the resolved data spec, the body model file (name, size, mtime), the frame selection
                  and chunking (frames warm-start from the previous one), each selected scan's size and
                  mtime, the initial joints file
    segmentation  the registration key and --all-cloth
    fusion        the segmentation key and the fusion point budget
    refinement    the fusion key
    a baseline    the recorded key of the stage whose outputs it is made from (toolkit.baselines.BUILT_ON)
    all_cloth/fusion, all_cloth/refinement   the all-cloth ablation (`--ablations all_cloth`): fusion and
                  refinement again on the same registrations, every point cloth: the registration key
                  and the fusion point budget, then the ablation's fusion key

The registration key covers all selected frames, not each frame: a frame's registration depends on its
warm-start chain (the key frames before it, the bridge frames between them, its chunk), but also on the
re-fit of badly fitted frames, whose test compares each frame's fit with the median of the whole
selection (toolkit.tracking). A frame whose chain another `--frames` leaves as it was may still be
re-fitted, or not, in the new selection, which only registering that selection tells; a key per frame
would need the fits before re-fit kept beside the final ones and the re-fits redone on the new
selection. So another frame selection redoes every registration.

The keys are recorded in `<sequence results>/provenance.json` when a stage starts. Finished outputs
are reused only under the key that made them: a stage whose recorded key differs from this run's (or
whose outputs carry no record) is stale, and its outputs and those of every stage made from them
(`AFTER`) are removed and redone (a baseline: its own outputs, which are also among those of the stage
it is made from). `run_lock` keeps a second run out of a results folder while one writes there.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shutil
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from toolkit.errors import UnderclothError
from toolkit.io_atomic import write_json

log = logging.getLogger(__name__)

STAGES = ("registration", "segmentation", "fusion", "refinement", "all_cloth/fusion", "all_cloth/refinement")
AFTER = {"segmentation": "registration", "fusion": "segmentation", "refinement": "fusion",
         "all_cloth/fusion": "registration", "all_cloth/refinement": "all_cloth/fusion"}  # what each is made from
RECORD = "provenance.json"
LOCK = ".lock"
TAKEOVER_TRIES, TAKEOVER_WAIT_S = 40, 0.05  # how long a run waits for a lock being taken over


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
    keys["all_cloth/fusion"] = digest({"after": keys["registration"], "all_cloth": True,
                                       "fusion_points": fusion_points})
    keys["all_cloth/refinement"] = digest({"after": keys["all_cloth/fusion"]})
    return keys


def baseline_keys(folder: Path, built_on: dict[str, str]) -> dict[str, str]:
    """The key of each baseline {name: the stage it is made from} in a sequence's results `folder`, from
    the key recorded there for that stage."""
    record = _read_record(folder)
    missing = sorted({stage for stage in built_on.values() if stage not in record})
    if missing:
        raise UnderclothError(f"{folder}: no record of the settings that made its {', '.join(missing)} "
                              f"({RECORD}); run `undercloth fit` into it again before the baselines")
    return {name: digest({"after": record[stage], "baseline": name}) for name, stage in built_on.items()}


def made_from(stage: str) -> list[str]:
    """The stage and every stage made from its outputs, directly or not, in STAGES order (a baseline: itself)."""
    def below(s: str) -> bool:
        return s == stage or (s in AFTER and below(AFTER[s]))
    return [s for s in STAGES if below(s)] if stage in STAGES else [stage]


def prepare_stage(folder: Path, stage: str, keys: dict[str, str], outputs: dict[str, list[Path]]) -> bool:
    """Before `stage` (a stage or a baseline) runs in a sequence's results `folder`: if its recorded key is
    not this run's, remove the outputs (`outputs[stage]`: folders and files) of it and of every stage made
    from it; then record this run's key. Returns whether anything was removed."""
    record = _read_record(folder)
    stale = record.get(stage) != keys[stage] and any(p.exists() for p in outputs[stage])
    if stale:
        later = made_from(stage)
        log.warning("%s: results of the %s stage were made with other settings; removing those of %s", folder,
                    stage, ", ".join(n for n in later if any(p.exists() for p in outputs[n])))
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
    """Hold `<folder>/.lock` while a run writes to folder: an exclusive lock (flock) on the file, which names
    the run (pid@host). A second run stops with an error naming the first. The kernel releases the lock when
    its process ends, however it ends, so the lock file a killed run left is taken over by the next run
    (atomically: of runs starting at once, one holds it and the others are refused), except one naming
    another machine (whose run this machine cannot see); the unfinished temporary files (`.*.part`) such a
    run left are then removed."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / LOCK
    fd = _acquire(lock)
    try:
        for part in folder.rglob(".*.part"):  # no run writes here but this one
            part.unlink(missing_ok=True)
        yield
    finally:
        if _names(fd, lock):  # removed while still held, so no other run holds this file meanwhile
            lock.unlink()
        os.close(fd)


def _acquire(lock: Path) -> int:
    """A descriptor of `lock` holding its flock, with this run's pid@host written in it."""
    host, holder = socket.gethostname(), None
    for _ in range(TAKEOVER_TRIES):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = _lock_holder(lock)
            if holder is None or (holder[1] == host and not _alive(holder[0])):
                time.sleep(TAKEOVER_WAIT_S)  # released, or being taken over: look again
                continue
            raise _busy(lock, holder) from None
        if not _names(fd, lock):  # the file was released and removed before we locked it
            os.close(fd)
            continue
        previous = _lock_holder(lock)
        if previous is not None and previous[1] != host:
            os.close(fd)
            raise _busy(lock, previous)
        if previous is not None:
            log.warning("%s: taking over the lock of an ended run (%s)", lock.parent,
                        f"pid {previous[0]}" if previous[0] > 0 else "its lock file damaged")
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}@{host}".encode())
        return fd
    raise UnderclothError(f"{lock.parent}: {lock} stays locked by a process of an ended undercloth run"
                          + (f" (pid {holder[0]})" if holder else "") + ", e.g. one of its workers; wait for it "
                          "to end, or end it")


def _busy(lock: Path, holder: tuple[int, str]) -> UnderclothError:
    pid, host = holder
    return UnderclothError(f"{lock.parent}: another undercloth run (pid {pid} on {host}) is writing these results; "
                           f"wait for it to finish, use another --out, or delete {lock} if that run is gone")


def _names(fd: int, lock: Path) -> bool:
    """Whether the path lock still names the file open as fd."""
    try:
        return os.stat(lock).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def _lock_holder(lock: Path) -> tuple[int, str] | None:
    """(pid, host) written in a lock file; None when it has gone or is empty; a damaged one counts as an
    ended run of this machine."""
    try:
        text = lock.read_bytes().decode(errors="replace")
    except FileNotFoundError:
        return None
    except OSError:
        return -1, socket.gethostname()
    if not text:
        return None
    pid, _, host = text.partition("@")
    try:
        return int(pid), host
    except ValueError:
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
