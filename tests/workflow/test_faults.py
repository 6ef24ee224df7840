"""Faults (issue 5): a real multi-process cluster, a killed worker, a task dying between a chunk's
data and its completion record, a killed run, a concurrent run, a damaged chunk, a failed sample."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr
import zarr

from storage.lock import LOCK_NAME
from storage.schema import COMPLETION

from .conftest import ANSWERED, sts_reach


def _open(store, group):
    return xr.open_zarr(store, group=group, consolidated=False)


def _completion(store, group) -> np.ndarray:
    """The completion record of a sample group (1: the chunk is done)."""
    return np.asarray(zarr.open_array(store / group / COMPLETION / "chunk_complete", mode="r")[:])


def _bounds_equal(a, b):
    A, B = _open(a, "bounds").load(), _open(b, "bounds").load()
    for name in A.data_vars:
        np.testing.assert_array_equal(A[name].values, B[name].values, err_msg=name)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# reference_store: tests/workflow/conftest.py (one serial run of SMALL per session, shared with test_repair.py)


class ProcessCluster:
    """`dask scheduler` and `dask worker` processes on 127.0.0.1, as the deploy recipe starts them."""

    def __init__(self, n_workers: int, env: dict | None = None):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        bin_dir = os.path.dirname(sys.executable)
        dask = os.path.join(bin_dir, "dask")
        full_env = {**os.environ, **(env or {})}
        self.scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                           "--dashboard-address", "127.0.0.1:0"], env=full_env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2)
        self.workers = [subprocess.Popen([dask, "worker", self.address, "--nthreads", "1", "--host", "127.0.0.1",
                                          "--no-nanny"], env=full_env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL) for _ in range(n_workers)]
        from distributed import Client

        with Client(self.address, timeout=60) as client:
            client.wait_for_workers(n_workers, timeout=120)

    def close(self):
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                p.kill()
            p.wait()


def test_multi_process_cluster_gives_identical_bounds(tmp_path, small_config, reference_store):
    """`--scheduler` of a cluster of two `dask worker` processes: the run connects to it (its address in the
    run's first line), the two worker processes ran every integration task between them (the tasks'
    pids), and the bounds equal a serial run's bit for bit."""
    cluster = ProcessCluster(2)
    try:
        store = tmp_path / "cluster.zarr"
        proc = sts_reach("run", "--config", str(small_config), "--store", str(store), "--scheduler", cluster.address,
                         "--no-report")
    finally:
        cluster.close()
    assert f"2 worker(s) at {cluster.address}" in proc.stderr
    ran = json.loads(proc.stdout)["integration_processes"]
    assert {int(pid) for pid in ran} == {w.pid for w in cluster.workers}  # both workers, and only they
    assert sum(ran.values()) == 3 + 2  # the small configuration's sample and validation chunks
    _bounds_equal(store, reference_store)


def _run_process(config, store, *where, env=None):
    return subprocess.Popen([sys.executable, "-m", "workflow.cli", "run", "--config", str(config), "--store",
                             str(store), *where, "--no-report"], env={**os.environ, **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _held_pid(hold, run, timeout: float = 600) -> int:
    """The pid of the process that stopped at the hold point (storage.faults.hold_point)."""
    deadline = time.time() + timeout
    while not hold.exists():
        assert run.poll() is None, f"the run ended ({run.returncode}) before the hold point:\n{run.communicate()[1][-3000:]}"
        assert time.time() < deadline, "no process reached the hold point"
        time.sleep(0.1)
    return int(hold.read_text())


def test_killed_worker_loses_nothing(tmp_path, small_config, reference_store):
    """The worker writing samples chunk 1 stops before its data (a test hook) and is killed (SIGKILL)
    there, holding that task: the scheduler reruns it on the other worker, and nothing is lost."""
    hold = tmp_path / "held"
    cluster = ProcessCluster(2, env={"STS_REACH_HOLD_AT": "chunk:samples:1", "STS_REACH_HOLD_FILE": str(hold)})
    store = tmp_path / "killed-worker.zarr"
    try:
        run = _run_process(small_config, store, "--scheduler", cluster.address)
        pid = _held_pid(hold, run)
        (victim,) = [w for w in cluster.workers if w.pid == pid]  # a worker, not the run, holds the chunk
        assert _completion(store, "samples")[1] == 0
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(timeout=60) == -signal.SIGKILL  # the fault happened: the worker is dead
        out, err = run.communicate(timeout=600)
        assert run.returncode in ANSWERED, err[-3000:]  # finished (6: the paper's θ1 requirement is violated)
        from distributed import Client

        with Client(cluster.address, timeout=60) as client:  # the scheduler saw it leave
            assert len(client.scheduler_info()["workers"]) == 1
    finally:
        cluster.close()
    assert np.all(_completion(store, "samples") == 1)
    assert json.loads(out)["computed_chunks"] == {"samples": 3, "validation": 2}
    _bounds_equal(store, reference_store)


def test_task_dying_between_data_and_record_is_recomputed(tmp_path, small_config, reference_store):
    """The worker process exits (os._exit) after writing samples chunk 1's data, before its record;
    the scheduler reruns the task on the other worker."""
    cluster = ProcessCluster(2, env={"STS_REACH_DIE_AT": "chunk:samples:1:data",
                                     "STS_REACH_DIE_ONCE_FILE": str(tmp_path / "died-once")})
    store = tmp_path / "died.zarr"
    try:
        sts_reach("run", "--config", str(small_config), "--store", str(store), "--scheduler", cluster.address,
                  "--no-report")
    finally:
        cluster.close()
    assert (tmp_path / "died-once").exists()
    _bounds_equal(store, reference_store)


def test_a_run_dying_between_a_chunks_data_and_its_record_leaves_the_chunk_incomplete(tmp_path, small_config,
                                                                                      reference_store):
    """The process exits (a test hook, os._exit) after samples chunk 1's data is written and before its
    completion record: the data is on disk and the record says incomplete, so the rerun computes that chunk
    (and the one never started) again, and the bounds equal the reference bit for bit."""
    store = tmp_path / "died.zarr"
    died = sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report",
                     env={"STS_REACH_DIE_AT": "chunk:samples:1:data"}, check=False)
    assert died.returncode == 99  # the hook's exit: it died there
    assert _completion(store, "samples").tolist() == [1, 0, 0]
    data = [f for f in (store / "samples" / "S_x" / "c").rglob("*") if f.is_file()]
    assert any(f.relative_to(store / "samples" / "S_x" / "c").parts[0] == "1" and f.stat().st_size > 0 for f in data)
    resumed = json.loads(sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial",
                                   "--no-report").stdout)
    assert resumed["computed_chunks"] == {"samples": 2, "validation": 0}
    _bounds_equal(store, reference_store)


# The kill points of the run: every chunk of the small configuration's (2 validation chunks, then 3 sample
# chunks: the simulation chunks go first, computed in this order by --serial) but the first, so that the kill
# always leaves completed chunks that the rerun must keep.
KILL_POINTS = [("validation", 1), ("samples", 0), ("samples", 1), ("samples", 2)]


@pytest.mark.parametrize("group, chunk", KILL_POINTS, ids=[f"{g}:{c}" for g, c in KILL_POINTS])
def test_killed_run_at_each_point_resumes(tmp_path, small_config, reference_store, group, chunk):
    """The run stops before writing the drawn chunk (a test hook) and is killed there (SIGKILL): that
    chunk and the later ones are missing; the rerun computes exactly those, and the bounds equal the
    reference bit for bit."""
    store, hold = tmp_path / "killed-run.zarr", tmp_path / "held"
    run = _run_process(small_config, store, "--serial",
                       env={"STS_REACH_HOLD_AT": f"chunk:{group}:{chunk}", "STS_REACH_HOLD_FILE": str(hold)})
    try:
        assert _held_pid(hold, run) == run.pid
        run.send_signal(signal.SIGKILL)
    finally:
        if run.poll() is None:
            run.kill()  # (after a failed assertion above: never leave it waiting at the hold point)
        run.communicate()
    assert run.returncode == -signal.SIGKILL
    missing = {g: [int(c) for c in np.flatnonzero(_completion(store, g) == 0)]
               for g in ("samples", "validation")}
    expected = {"samples": [0, 1, 2], "validation": [0, 1]}
    expected[group] = [c for c in expected[group] if c >= chunk]
    if group == "samples":
        expected["validation"] = []
    assert missing == expected  # the fault happened where it was meant to
    assert not (store / "bounds").exists()
    resumed = json.loads(sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial",
                                   "--no-report").stdout)
    assert resumed["computed_chunks"] == {g: len(c) for g, c in missing.items()}  # exactly what was missing
    _bounds_equal(store, reference_store)


def test_concurrent_run_is_refused_and_a_dead_runs_lock_is_not(tmp_path, small_config):
    """The first run stops before its first chunk (a test hook), holding the store's lock, so the second
    run meets a live lock however fast the first would otherwise finish; then it dies holding it."""
    store, hold = tmp_path / "locked.zarr", tmp_path / "held"
    first = _run_process(small_config, store, "--serial",
                         env={"STS_REACH_HOLD_AT": "chunk:validation:0", "STS_REACH_HOLD_FILE": str(hold)})
    try:
        assert _held_pid(hold, first) == first.pid
        assert (store / LOCK_NAME).exists()
        second = sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report",
                           check=False)
        assert second.returncode == 3 and "another sts-reach run" in second.stderr
        first.send_signal(signal.SIGKILL)  # dies holding the lock
    finally:
        if first.poll() is None:
            first.kill()
        first.communicate()
    assert first.returncode == -signal.SIGKILL
    assert (store / LOCK_NAME).exists()
    sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report")
    assert not (store / LOCK_NAME).exists()


def test_damaged_chunk_is_reported_and_recomputed(tmp_path, small_config, reference_store):
    import shutil

    store = tmp_path / "damaged.zarr"
    shutil.copytree(reference_store, store)
    chunk_files = sorted((store / "samples" / "S_x" / "c").rglob("*"))
    chunk_files = [f for f in chunk_files if f.is_file()]
    chunk_files[1].unlink()  # a deleted chunk file
    x_files = [f for f in sorted((store / "samples" / "x" / "c").rglob("*")) if f.is_file()]
    x_files[2].write_bytes(x_files[2].read_bytes()[:10])  # a truncated one
    status = sts_reach("status", "--store", str(store), check=False)
    assert status.returncode == 1
    report = json.loads(status.stdout)
    assert report["groups"]["samples"]["damaged"] == [1, 2]
    resumed = json.loads(sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial",
                                   "--no-report").stdout)
    assert resumed["computed_chunks"]["samples"] == 2
    _bounds_equal(store, reference_store)
    assert json.loads(sts_reach("status", "--store", str(store)).stdout)["complete"]
