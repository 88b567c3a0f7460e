"""Dask runs: a LocalCluster with two worker processes gives the local run's results, survives a
worker killed mid-task, and a re-run redoes only what is missing."""

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from toolkit import executor
from toolkit.errors import UnderclothError
from toolkit.executor import (check_cluster, dask_client, disconnect, is_distributed, run_concurrently, run_tasks,
                              slots)

distributed = pytest.importorskip("distributed")
dask = pytest.importorskip("dask")

SEQ = "shortlong_hips"
STAGES = ("registration", "labels", "fusion", "detailed")


def _local_cluster(home: Path):
    """Two single-threaded worker processes started from their own folder `home` (not the tests' cwd); the
    scheduler's HTTP server on any free port, so that clusters never compete for one."""
    old = os.getcwd()
    os.chdir(home)
    try:
        return distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                        local_directory=str(home))
    finally:
        os.chdir(old)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = _local_cluster(tmp_path_factory.mktemp("workers_cwd"))
    yield c
    disconnect(c.scheduler_address)
    c.close()


def _square(x, y=0):
    return {"x": x, "value": x * x + y}


def _die_once(i, marker):
    """Kill this worker process the first time item 1 runs (a marker file remembers), then succeed."""
    m = Path(marker)
    if i == 1 and not m.exists():
        m.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return {"i": i, "pid": os.getpid()}


def _die_always(i):
    os.kill(os.getpid(), signal.SIGKILL)


def _fail(i):
    raise UnderclothError(f"item {i}: bad input")


def test_scheduler_addresses():
    assert not is_distributed("local") and not is_distributed(None)
    assert is_distributed("tcp://127.0.0.1:8786")
    with pytest.raises(UnderclothError, match="tcp://host:8786"):
        is_distributed("127.0.0.1:8786")
    assert slots(3, "local") == 3


def test_unreachable_scheduler_names_the_fix(monkeypatch):
    monkeypatch.setattr(executor, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(UnderclothError, match="dask scheduler"):
        run_tasks(_square, [(1,)], scheduler="tcp://127.0.0.1:9")


def test_cluster_returns_small_results_in_item_order(cluster):
    items = [(i, 1) for i in range(7)]
    assert run_tasks(_square, items, scheduler=cluster.scheduler_address) == [_square(*it) for it in items]
    assert slots(1, cluster.scheduler_address) == 2


def test_concurrent_callers_share_one_client(cluster):
    address = cluster.scheduler_address

    def job(k):
        return run_tasks(_square, [(k, i) for i in range(3)], scheduler=address)

    got = run_concurrently(job, [(k,) for k in range(4)], address, limit=4)
    assert got == [[_square(k, i) for i in range(3)] for k in range(4)]
    assert len(executor._clients) == 1


def test_task_errors_reach_the_caller(cluster):
    with pytest.raises(UnderclothError, match="item 0: bad input"):
        run_tasks(_fail, [(0,)], scheduler=cluster.scheduler_address)


def test_task_whose_worker_dies_is_rerun_elsewhere(cluster, tmp_path):
    marker = tmp_path / "died"
    out = run_tasks(_die_once, [(i, str(marker)) for i in range(4)], scheduler=cluster.scheduler_address)
    assert [r["i"] for r in out] == [0, 1, 2, 3]
    assert marker.is_file() and out[1]["pid"] != int(marker.read_text())


@pytest.mark.slow
def test_task_that_keeps_killing_workers_stops_the_run(tmp_path):
    """On a cluster of its own, so that no later test waits for the killed workers to restart (seconds on an
    idle machine, minutes on a loaded one); the run itself waits for each restart as long as it takes."""
    deaths = dask.config.get("distributed.scheduler.allowed-failures") + 1
    own = _local_cluster(tmp_path)
    try:
        with pytest.raises(UnderclothError, match=f"killed the {deaths} workers that ran it.*run the same command again"):
            run_tasks(_die_always, [(0,)], scheduler=own.scheduler_address)
    finally:
        disconnect(own.scheduler_address)
        own.close()


def test_check_cluster_sees_shared_folders(cluster, tmp_path):
    check_cluster(cluster.scheduler_address, inputs=[tmp_path], outputs=[tmp_path / "out"])
    assert (tmp_path / "out").is_dir() and not list((tmp_path / "out").iterdir())
    with pytest.raises(UnderclothError, match="cannot see this folder"):
        check_cluster(cluster.scheduler_address, inputs=[tmp_path / "missing"])


def test_fusion_keeps_each_frames_share_of_points():
    from toolkit.fusion import FusionScan, merge, thin

    n = 1000
    parts = [FusionScan(np.c_[np.arange(n), np.full(n, k), np.zeros(n)].astype(float), np.tile([0, 0, 1.0], (n, 1)),
                        np.arange(n), np.random.default_rng(k).random((n, 3)), np.full(n, k)) for k in range(4)]
    thinned = [thin(p, 250, seed=k) for k, p in enumerate(parts)]
    assert all(t.points.shape == (250, 3) for t in thinned)
    assert all(np.array_equal(t.points[:, 0], t.labels) and np.all(np.diff(t.labels) > 0) for t in thinned)
    assert all(np.array_equal(t.colors, p.colors[t.labels]) for t, p in zip(thinned, parts))
    assert np.array_equal(thin(parts[0], 250, seed=0).labels, thinned[0].labels)
    assert thin(parts[0], n) is parts[0]
    fused = merge(thinned, 1000)
    assert fused.points.shape == (1000, 3) and np.array_equal(np.bincount(fused.frame), [250] * 4)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A tiny synthetic BUFF-like sequence: 4 coloured frames of about 3k vertices."""
    from toolkit.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("data")
    generate(SynthConfig(out=root, garments=["shortlong"], actions=["hips"], frames=4, resolution=3000,
                         models={"female": "test", "male": "test"}), progress=False)
    return root


def _options(**kw):
    from toolkit.pipeline import FitOptions

    return FitOptions(model="test", chunk=3, **kw)  # key frames 1 and 4, chunk tasks fit 2-3


@pytest.fixture(scope="module")
def reference(dataset, tmp_path_factory):
    """The same fit run in this process."""
    from toolkit.pipeline import fit_path

    out = tmp_path_factory.mktemp("local")
    fit_path(dataset, out, _options())
    return out / "00001" / SEQ


def _results(folder: Path) -> dict[str, Path]:
    """Result files under their final names, by path relative to the sequence folder."""
    return {str(p.relative_to(folder)): p for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".part") and p.name != "run.json"}


def _assert_same_results(got: Path, want: Path) -> None:
    from toolkit.scan import read_mesh

    a, b = _results(got), _results(want)
    assert sorted(a) == sorted(b)
    assert all(any(k.startswith(s + "/") for k in a) for s in STAGES)
    for name, path in a.items():
        if path.suffix == ".npz":
            with np.load(path) as x, np.load(b[name]) as y:
                assert sorted(x.files) == sorted(y.files)
                for key in x.files:
                    if key != "timing_values" and x[key].dtype.kind == "f":
                        np.testing.assert_allclose(x[key], y[key], rtol=0, atol=1e-9, err_msg=f"{name}:{key}")
                    elif key != "timing_values":
                        assert np.array_equal(x[key], y[key]), f"{name}:{key}"
        elif path.suffix == ".npy":
            assert np.array_equal(np.load(path), np.load(b[name])), name
        elif path.suffix == ".ply":
            (V1, F1), (V2, F2) = read_mesh(path, require_faces=False), read_mesh(b[name], require_faces=False)
            np.testing.assert_allclose(V1, V2, rtol=0, atol=1e-6, err_msg=name)
            assert (F1 is None and F2 is None) or np.array_equal(F1, F2), name


@pytest.mark.slow
def test_cluster_fit_equals_local_fit(cluster, dataset, reference, tmp_path, monkeypatch):
    from toolkit.pipeline import fit_path

    monkeypatch.chdir(tmp_path)
    os.symlink(dataset, tmp_path / "data")
    run, = fit_path("data", "out", _options(scheduler=cluster.scheduler_address))
    got = tmp_path / "out" / "00001" / SEQ
    _assert_same_results(got, reference)
    assert Path(run["dataset"]).is_absolute() and run["registered"] == [1, 2, 3, 4]
    assert not list(tmp_path.glob("out/**/*.part"))


def _kill_worker_running(client, prefix: str, suffix: str, timeout_s: float) -> bool:
    """SIGKILL the worker process running a task whose key starts with prefix and ends with suffix."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for worker, keys in client.processing().items():
            if any(str(k).startswith(prefix) and str(k).endswith(suffix) for k in keys):
                pid = client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                return True
        time.sleep(0.02)
    return False


@pytest.mark.slow
def test_worker_killed_mid_chunk_loses_nothing(cluster, dataset, reference, tmp_path):
    """Kill the worker registering frames 2-3 (after key frames 1 and 4) once frame 2 is written: the chunk
    is redone elsewhere, reusing frame 2; the results equal the local run's; then a re-run after losing files redoes only those."""
    from toolkit.pipeline import fit_path

    out = tmp_path / "out"
    seq_out = out / "00001" / SEQ
    client = dask_client(cluster.scheduler_address)
    first = seq_out / "registration" / f"{SEQ}.000002.ply"
    result: dict = {}

    def fit():
        try:
            result["runs"] = fit_path(dataset, out, _options(scheduler=cluster.scheduler_address))
        except UnderclothError as exc:
            result["error"] = exc

    worker = threading.Thread(target=fit)
    worker.start()
    deadline = time.monotonic() + 180
    while not first.is_file() and worker.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    killed = _kill_worker_running(client, "register_chunk-", "-0", timeout_s=5)
    worker.join(timeout=300)
    assert not worker.is_alive()
    if "error" in result:
        result["runs"] = fit_path(dataset, out, _options(scheduler=cluster.scheduler_address))
    run, = result["runs"]
    assert killed
    _assert_same_results(seq_out, reference)
    assert run["reused"]["registration"] >= 1

    for name in (f"registration/{SEQ}.000003.npz", f"detailed/{SEQ}.000004.ply", "labels/labels.000002.npy"):
        (seq_out / name).unlink()
    run, = fit_path(dataset, out, _options(scheduler=cluster.scheduler_address))
    _assert_same_results(seq_out, reference)
    assert run["reused"]["registration"] == 3
    assert sum(1 for p in (seq_out / "detailed").glob("*.npz")) == 4
