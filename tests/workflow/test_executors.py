"""The executors' warm-up: once on every worker of a cluster, not waited for; nothing in one process."""

import os
import time
from pathlib import Path

from workflow.executors import DaskExecutor, SerialExecutor


def _mark(folder: str) -> None:
    time.sleep(0.5)  # still running when warm_up returns
    (Path(folder) / str(os.getpid())).write_text("warm")


def test_warm_up_runs_once_on_each_worker_without_waiting(tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        executor = DaskExecutor(client, show_progress=False)
        begin = time.perf_counter()
        executor.warm_up(_mark, str(tmp_path))
        assert time.perf_counter() - begin < 0.5 and not list(tmp_path.iterdir())  # returned before the tasks ended
        deadline = time.time() + 60
        while len(list(tmp_path.iterdir())) < 2 and time.time() < deadline:
            time.sleep(0.1)
        worker_pids = set(client.run(os.getpid).values())
    marked = {int(p.name) for p in tmp_path.iterdir()}
    assert marked == worker_pids and len(marked) == 2, (marked, worker_pids)


def test_serial_warm_up_calls_nothing(tmp_path):
    SerialExecutor().warm_up(_mark, str(tmp_path))
    time.sleep(0.6)
    assert not list(tmp_path.iterdir())
