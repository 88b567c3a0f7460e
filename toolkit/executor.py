"""Run independent tasks here (processes) or on a Dask cluster, with progress and resumability.

A task is a picklable callable plus arguments that writes its own result files
atomically and returns a small summary; `run_tasks` skips nothing itself: each
task checks whether its outputs exist, so a re-run after a crash or a lost
worker redoes only what is missing. Tasks are idempotent (same inputs, same
files), so a task that Dask runs twice (its worker was lost, or looked lost)
writes the same bytes twice and nothing else.

On a cluster (`scheduler="tcp://host:port"`) every worker must import the same
undercloth (install it on each machine) and see the data and results folders
at the same absolute paths (shared storage); `check_cluster` verifies both
before any work is sent. A task that raises is retried RETRIES times (a
transient error on shared storage); a task whose worker dies is re-run on
another worker by the scheduler, and given up once `allowed-failures` + 1
workers died running it (Dask's `distributed.scheduler.allowed-failures`,
default 3): the run then stops with what it has written kept.
"""

from __future__ import annotations

import logging
import logging.handlers
import multiprocessing
import os
import signal
import threading
import uuid
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

from tqdm import tqdm

from toolkit.errors import UnderclothError

log = logging.getLogger(__name__)

LOCAL = ("local", "", None)
RETRIES = 3
CONNECT_TIMEOUT_S = 30
WORKER_WAIT_S = 60

_clients: dict = {}
_clients_lock = threading.Lock()


def _worker_init() -> None:
    """Set up a worker process: one BLAS/OpenMP thread (so N workers use N cores); Ctrl-C is the
    parent's to handle (it stops the workers with SIGTERM, which ends them quietly, removing their
    unfinished temporary files)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_quietly)


def _exit_quietly(signum, frame):
    raise SystemExit(128 + signum)


def is_distributed(scheduler: str | None) -> bool:
    """True for a Dask scheduler address (tcp://host:port, tls://...), False for 'local'."""
    if scheduler in LOCAL:
        return False
    if "://" not in str(scheduler):
        raise UnderclothError(f"--scheduler {scheduler!r}: expected 'local' or the address of a Dask scheduler, "
                              "e.g. tcp://host:8786 (printed by `dask scheduler`)")
    return True


def dask_client(address: str):
    """The connected Dask Client for a scheduler address, made once per process and reused.

    The first connection waits for at least one worker and checks that every
    worker has undercloth installed (see `check_cluster`).
    """
    with _clients_lock:
        client = _clients.get(address)
        if client is not None and client.status == "running":
            return client
        client = _connect(address)
        _check_workers(client, address)
        _clients[address] = client
        return client


def disconnect(address: str | None = None) -> None:
    """Close the cached Dask client of one scheduler address (None: all of them)."""
    with _clients_lock:
        for key in [address] if address is not None else list(_clients):
            client = _clients.pop(key, None)
            if client is not None:
                client.close()


def _connect(address: str):
    try:
        from distributed import Client
    except ImportError as exc:
        raise UnderclothError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from exc
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UnderclothError(f"cannot reach the Dask scheduler at {address} ({exc}); start one with "
                              "`dask scheduler` (and `dask worker <address>` on each machine) or use "
                              "--scheduler local") from exc


def _check_workers(client, address: str) -> None:
    """Wait for a worker, then fail naming the workers that cannot import undercloth; warn on other versions."""
    from importlib.metadata import version

    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        client.close()
        raise UnderclothError(f"the Dask scheduler at {address} has no workers after {WORKER_WAIT_S} s; start "
                              f"`dask worker {address}` on each machine (with undercloth installed)") from None
    here = version("undercloth")
    found = client.run(version, "undercloth", on_error="return")
    missing = sorted(w for w, v in found.items() if not isinstance(v, str))
    if missing:
        client.close()
        raise UnderclothError(f"Dask workers {', '.join(missing)} (scheduler {address}) cannot import undercloth; "
                              f"install it on every worker machine (pip install undercloth=={here}, or the same "
                              "checkout with pip install -e) and restart their `dask worker`")
    other = sorted(f"{w} ({v})" for w, v in found.items() if v != here)
    if other:
        log.warning("Dask workers run another undercloth version than this one (%s): %s", here, ", ".join(other))


def _read_token(path: str) -> str | None:
    """The text of a marker file, or None when this machine cannot see it."""
    try:
        return Path(path).read_text()
    except OSError:
        return None


def check_cluster(scheduler: str | None, inputs: Iterable[str | Path] = (), outputs: Iterable[str | Path] = ()) -> None:
    """Before a cluster run: every worker must see the input folders and share the output folders.

    Inputs must exist at the same absolute path on every worker; each output
    folder is created here and a marker file written into it must be readable
    by every worker (the same storage, not a local folder of the same name).
    A no-op for local runs.
    """
    if not is_distributed(scheduler):
        return
    client = dask_client(scheduler)
    for folder in inputs:
        folder = str(Path(folder).absolute())
        seen = client.run(os.path.isdir, folder, on_error="return")
        blind = sorted(w for w, ok in seen.items() if ok is not True)
        if blind:
            raise UnderclothError(f"{folder}: Dask workers {', '.join(blind)} cannot see this folder; put the data "
                                  "on storage every worker mounts at the same path")
    for folder in outputs:
        folder = Path(folder).absolute()
        folder.mkdir(parents=True, exist_ok=True)
        token = uuid.uuid4().hex
        marker = folder / f".undercloth-shared-{token}"
        marker.write_text(token)
        try:
            seen = client.run(_read_token, str(marker), on_error="return")
        finally:
            marker.unlink()
        blind = sorted(w for w, t in seen.items() if t != token)
        if blind:
            raise UnderclothError(f"{folder}: Dask workers {', '.join(blind)} do not share this results folder "
                                  "with this machine; put it on storage every worker mounts at the same path")


def slots(workers: int, scheduler: str | None) -> int:
    """How many tasks run at once: `workers` here, or the Dask cluster's worker threads."""
    if not is_distributed(scheduler):
        return max(1, int(workers))
    return max(1, sum(dask_client(scheduler).nthreads().values()))


class _Progress:
    """A bar counting work units (e.g. frames) of a set of tasks: a task reports the units it finishes with
    `tick()` (from a worker process through a queue), and when it ends the bar is topped up to its size, so
    tasks that never tick (on a Dask cluster) still move it."""

    def __init__(self, sizes: list[int], desc: str, unit: str):
        self.sizes, self.counted, self.ended = sizes, [0] * len(sizes), [False] * len(sizes)
        self.bar = tqdm(total=sum(sizes), desc=desc, unit=unit, leave=False)
        self.lock = threading.Lock()

    def tick(self, index: int, units: int = 1) -> None:
        with self.lock:
            units = 0 if self.ended[index] else min(units, self.sizes[index] - self.counted[index])
            if units > 0:
                self.counted[index] += units
                self.bar.update(units)

    def end(self, index: int) -> None:
        with self.lock:
            self.ended[index] = True
            self.bar.update(self.sizes[index] - self.counted[index])

    def listen(self, queue) -> threading.Thread:
        """A thread taking what worker processes put on queue: ticks (task index, units) for the bar and log
        records, handled here by the logger that made them (so they print through this process's handlers,
        above the bar); None stops it."""
        def loop():
            while (item := queue.get()) is not None:
                if isinstance(item, logging.LogRecord):
                    logging.getLogger(item.name).handle(item)
                else:
                    self.tick(*item)
        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        return thread


_tick_to: Callable | None = None  # where tick() reports in this process: a bar's tick, or a put on the queue
_task_index = 0


def tick(units: int = 1) -> None:
    """Report finished units of work (frames) of the running task to its progress bar (no-op elsewhere)."""
    if _tick_to is not None:
        _tick_to(_task_index, units)


def ticking(items: Iterable) -> Iterator:
    """The items (frames) of a task's loop, each reported finished (tick) once the loop body is done with it,
    also when it `continue`s."""
    for item in items:
        yield item
        tick()


def _pool_worker_init(queue, level: int) -> None:
    """A pool worker: ticks and log records (of `level` and above, the parent's level) go to the parent
    through queue."""
    global _tick_to
    _worker_init()
    root = logging.getLogger()
    root.handlers = [logging.handlers.QueueHandler(queue)]
    root.setLevel(level)
    _tick_to = partial(_put_tick, queue)


def _put_tick(queue, index: int, units: int) -> None:
    queue.put((index, units))


def _indexed(index: int, fn: Callable, *args):
    """Run fn(*args) as task number index (what tick() reports)."""
    global _task_index
    _task_index = index
    return fn(*args)


def run_tasks(fn: Callable, items: Sequence[tuple], *, workers: int = 1, scheduler: str = "local",
              desc: str = "tasks", sizes: Sequence[int] | None = None, unit: str = "task") -> list:
    """Call fn(*item) for every item and return the results in item order.

    workers 1 runs in this process; workers > 1 uses a process pool; a scheduler
    address `tcp://host:port` submits the tasks to an existing Dask cluster.
    The progress bar counts `sizes[i]` units (of `unit`) for item i (default 1
    task each); a task may call `tick()` after each unit (or loop over `ticking(frames)`)
    to move it as it goes. Pool workers log at this process's level, through it.
    """
    global _tick_to
    items = list(items)
    if not items:
        return []
    progress = _Progress(list(sizes) if sizes is not None else [1] * len(items), desc, unit)
    try:
        if is_distributed(scheduler):
            return _run_dask(fn, items, scheduler, desc, progress)
        if workers <= 1 or len(items) == 1:
            _tick_to, results = progress.tick, []
            try:
                for i, item in enumerate(items):
                    results.append(_indexed(i, fn, *item))
                    progress.end(i)
            finally:
                _tick_to = None
            return results
        return _run_pool(fn, items, workers, desc, progress)
    finally:
        progress.bar.close()


def _run_pool(fn: Callable, items: list[tuple], workers: int, desc: str, progress: _Progress) -> list:
    """run_tasks on a local process pool; the workers' ticks and log records come back through a queue."""
    results: list = [None] * len(items)
    queue = multiprocessing.get_context().Queue()
    listener = progress.listen(queue)
    try:
        with ProcessPoolExecutor(max_workers=min(workers, len(items)), initializer=_pool_worker_init,
                                 initargs=(queue, logging.getLogger().getEffectiveLevel())) as pool:
            try:
                futures = {pool.submit(_indexed, i, fn, *item): i for i, item in enumerate(items)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    progress.end(futures[fut])
            except KeyboardInterrupt:
                for process in multiprocessing.active_children():
                    process.terminate()
                raise
    except BrokenProcessPool as exc:
        raise UnderclothError(f"{desc}: a worker process died (out of memory?); finished results are kept, "
                              "run the same command again to do the rest") from exc
    finally:
        queue.put(None)
        listener.join()
        queue.close()
    return results


def _run_dask(fn: Callable, items: list[tuple], address: str, desc: str, progress: _Progress) -> list:
    """Submit the tasks to a Dask scheduler, gather each small result as it ends and release it.

    Releasing at once keeps the scheduler from recomputing finished tasks when
    the worker that held their result is lost later.
    """
    from distributed import KilledWorker
    from distributed.utils import CancelledError
    from distributed import as_completed as dask_completed

    client = dask_client(address)
    run = uuid.uuid4().hex[:8]
    name = getattr(fn, "__name__", "task")
    futures = [client.submit(fn, *item, key=f"{name}-{run}-{i}", pure=False, retries=RETRIES)
               for i, item in enumerate(items)]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list = [None] * len(items)
    try:
        completed = dask_completed(futures, loop=client.loop)
        for fut in completed:
            results[index[fut.key]] = fut.result()
            progress.end(index[fut.key])
            fut.release()
    except KilledWorker as exc:
        raise UnderclothError(f"{desc}: task {exc.task} killed the {exc.allowed_failures + 1} workers that ran it "
                              "(out of memory? see the `dask worker` logs); finished results are kept, run the "
                              "same command again to do the rest") from exc
    except ModuleNotFoundError as exc:
        raise UnderclothError(f"{desc}: a Dask worker cannot import {exc.name!r}; install undercloth (with its "
                              "dependencies) on every worker machine") from exc
    except CancelledError as exc:
        reason = getattr(exc, "reason", None) or exc
        raise UnderclothError(f"{desc}: the Dask scheduler at {address} dropped the tasks ({reason}); finished "
                              "results are kept, run the same command again to do the rest") from exc
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
    return results


def run_concurrently(fn: Callable, items: Sequence[tuple], scheduler: str | None, limit: int) -> list:
    """Call fn(*item) for every item, up to `limit` at once in threads when the work runs on a Dask cluster
    (the threads only submit tasks and wait), one after another otherwise; results in item order."""
    items = list(items)
    if not is_distributed(scheduler) or len(items) <= 1 or limit <= 1:
        return [fn(*item) for item in items]
    with ThreadPoolExecutor(max_workers=min(limit, len(items))) as pool:
        return list(pool.map(lambda item: fn(*item), items))


def chunks(values: Iterable, size: int) -> list[list]:
    """Split values into consecutive lists of at most `size` items."""
    values = list(values)
    size = max(1, int(size))
    return [values[i:i + size] for i in range(0, len(values), size)]
