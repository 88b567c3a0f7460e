"""Run independent tasks here (processes) or on a Dask cluster, with progress and resumability.

A task is a picklable callable plus arguments that writes its own result files
atomically and returns a small summary; `run_tasks` skips nothing itself: each
task checks whether its outputs exist, so a re-run after a crash or a lost
worker redoes only what is missing.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterable, Sequence

from tqdm import tqdm

from toolkit.errors import UnderclothError

log = logging.getLogger(__name__)


def _single_thread_env() -> None:
    """Keep BLAS/OpenMP to one thread per worker process so N workers use N cores."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def run_tasks(fn: Callable, items: Sequence[tuple], *, workers: int = 1, scheduler: str = "local",
              desc: str = "tasks") -> list:
    """Call fn(*item) for every item and return the results in item order.

    workers 1 runs in this process; workers > 1 uses a process pool; a scheduler
    address `tcp://host:port` submits the tasks to an existing Dask cluster.
    """
    items = list(items)
    if not items:
        return []
    if scheduler not in ("local", "", None):
        return _run_dask(fn, items, scheduler, desc)
    if workers <= 1 or len(items) == 1:
        return [fn(*item) for item in tqdm(items, desc=desc, unit="task", leave=False)]
    results: list = [None] * len(items)
    with ProcessPoolExecutor(max_workers=min(workers, len(items)), initializer=_single_thread_env) as pool:
        futures = {pool.submit(fn, *item): i for i, item in enumerate(items)}
        for fut in tqdm(as_completed(futures), total=len(items), desc=desc, unit="task", leave=False):
            results[futures[fut]] = fut.result()
    return results


def _run_dask(fn: Callable, items: list[tuple], address: str, desc: str) -> list:
    """Submit the tasks to a Dask distributed scheduler; retried tasks redo only missing outputs."""
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError as exc:
        raise UnderclothError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from exc
    try:
        client = Client(address, timeout=30)
    except OSError as exc:
        raise UnderclothError(f"cannot reach the Dask scheduler at {address} ({exc}); "
                              "start one with `dask scheduler` or use --scheduler local") from exc
    with client:
        futures = [client.submit(fn, *item, pure=False, retries=3) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list = [None] * len(items)
        for fut in tqdm(dask_completed(futures), total=len(items), desc=desc, unit="task", leave=False):
            results[index[fut.key]] = fut.result()
    return results


def chunks(values: Iterable, size: int) -> list[list]:
    """Split values into consecutive lists of at most `size` items."""
    values = list(values)
    size = max(1, int(size))
    return [values[i:i + size] for i in range(0, len(values), size)]
