"""The executors' warm-up: once on every worker of a cluster, not waited for; nothing in one process. The
local cluster's workers: forked from one process that imported the task module. Progress lines: whole."""

import os
import time
from pathlib import Path

import numpy as np

from workflow.run.executors import DaskExecutor, SerialExecutor


def _mark(folder: str) -> None:
    time.sleep(2.0)  # still running when warm_up returns (<0.5 s, asserted), with margin on a loaded machine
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


def test_a_workers_warm_up_keeps_the_configuration_the_client_sent(monkeypatch):
    """warm_up_run with the client's configuration pickled whole: the worker's tasks then load that one,
    closed loop included, without building it again; one sent for another configuration is not used."""
    from workflow.run import tasks
    from workflow.config import RunConfig

    config = RunConfig.from_dict({"sampling": {"samples": 7}})
    other = RunConfig.from_dict({"sampling": {"samples": 9}})
    packed = tasks.packed_config(config)
    tasks.load_config.cache_clear()
    real = RunConfig.from_dict.__func__
    built = []

    def counting(cls, data):
        built.append(data["sampling"]["samples"])
        return real(cls, data)

    monkeypatch.setattr(RunConfig, "from_dict", classmethod(counting))
    tasks.warm_up_run(config.to_json(), packed)
    got = tasks.load_config(config.to_json())
    assert built == [] and got.hash == config.hash
    np.testing.assert_array_equal(got.problem.closed_loop.gain.table.y_old, config.problem.closed_loop.gain.table.y_old)
    tasks.warm_up_run(other.to_json(), packed)  # not this configuration's: built here
    assert built == [9] and tasks.load_config(other.to_json()).hash == other.hash
    tasks.load_config.cache_clear()


def test_a_serial_runs_tasks_use_the_configuration_it_built_and_keep_nothing_else():
    """keep_in_process: the tasks of this process load the very configuration the run built (its closed loop not
    built again from the JSON); once loaded, nothing is held beside load_config's bounded cache, so that a search's
    worker, which meets hundreds of designs, does not grow with them."""
    from workflow.config import RunConfig
    from workflow.run import tasks

    tasks.load_config.cache_clear()
    config = RunConfig.from_dict({"problem": {"system": "pendulum"}, "sampling": {"samples": 5}})
    tasks.keep_in_process(config)
    assert tasks.load_config(config.to_json()) is config and config.to_json() not in tasks._RECEIVED
    again = RunConfig.from_dict({"problem": {"system": "pendulum"}, "sampling": {"samples": 5}})
    tasks.keep_in_process(again)  # loaded already (a design's task loads its configuration first)
    assert tasks.load_config(config.to_json()) is config and config.to_json() not in tasks._RECEIVED
    tasks.load_config.cache_clear()


def _worker_state() -> tuple[bool, int, str | None]:
    import sys

    return "workflow.run.tasks" in sys.modules, os.getppid(), os.environ.get("OMP_NUM_THREADS")


def test_local_cluster_workers_are_forked_from_one_process_that_imported_the_task_module():
    """Every worker has the task module before its first task, and one parent that is not this process
    (the fork server); its environment is a spawned worker's (one BLAS thread)."""
    from distributed import Client

    from workflow.run.executors import local_cluster, start_worker_server

    assert start_worker_server()  # Linux has multiprocessing's forkserver
    with local_cluster(2) as cluster, Client(cluster) as client:
        states = list(client.run(_worker_state).values())
    assert len(states) == 2 and all(imported and threads == "1" for imported, _, threads in states), states
    parents = {parent for _, parent, _ in states}
    assert len(parents) == 1 and os.getpid() not in parents, (parents, os.getpid())


def test_a_forked_worker_that_dies_is_replaced_and_the_cluster_goes_on():
    """A killed worker (SIGKILL, certain) is restarted by its nanny, spawned from this process, and runs
    the next task."""
    import signal

    from distributed import Client

    from workflow.run.executors import local_cluster

    with local_cluster(1) as cluster, Client(cluster) as client:
        (pid,) = client.run(os.getpid).values()
        os.kill(pid, signal.SIGKILL)
        deadline = time.time() + 60
        pids: set = set()
        while time.time() < deadline and (not pids or pid in pids):
            time.sleep(0.2)
            try:
                pids = set(client.run(os.getpid).values())
            except Exception:  # between the death and the new worker's registration
                pids = set()
        (state,) = client.run(_worker_state).values()
        assert client.submit(sum, [1, 2, 3]).result(timeout=60) == 6
    assert pid not in pids and state[1] == os.getpid(), (pid, pids, state)


_SHARE_PROBE = """
import json, sys
from workflow.config import RunConfig
from workflow.run.tasks import compile_shared
config = RunConfig.from_file(None)
ran = compile_shared(config, int(sys.argv[1]), 2)
from workflow.run.tasks import simulate
d = config.description
simulate(config, d.box.nominal[None], False, d.t_eval[:3])
from sts_core.sensitivity import _each_serial
from sts_core.systems.sts import kernels
from sts_core.validation import _accumulate, _scan
compiled = {name: sum(k.stats.cache_misses.values()) for name, k in
            (("step loop", _each_serial), ("scan", _scan), ("accumulate", _accumulate))}
compiled["sensitivity callback"] = 1 - kernels.callback("sensitivity_rhs").cache_hits
compiled["simulation callback"] = 1 - kernels.callback("rhs").cache_hits
compiled["schedule"] = 1 - kernels.callback("schedule").cache_hits
print(json.dumps({"ran": ran, "compiled": compiled}))
"""


def test_the_workers_of_a_first_run_compile_each_kernel_once_between_them(tmp_path):
    """Two workers' warm-ups (compile_shared, parts 0 and 1 of 2) at once on an empty numba cache: every
    piece is run in both (taken at once or waited for), and each kernel compiles in exactly one of them,
    the other loading it from the cache; then a simulation compiles nothing more."""
    import json
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"), "TMPDIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", _SHARE_PROBE, str(part)], env=env, cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for part in (0, 1)]
    results = []
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
        results.append(json.loads(out))
    for r in results:
        assert set(r["ran"]) == {"step loop", "checks", "schedule", "simulation callback", "sensitivity callback"}
    assert list(tmp_path.glob("sts-reach-compile-*/*-step-loop.lock"))  # the locks were these processes' own
    for kernel in results[0]["compiled"]:
        counts = sorted(r["compiled"][kernel] for r in results)
        assert counts[0] == 0 and counts[1] >= 1, (kernel, results)


def test_a_log_line_is_one_write_so_that_threads_do_not_split_it(monkeypatch):
    """The refinement's searches and witness segments log from two threads at once; print() writes the
    text and its newline apart, so their lines ran together ("falsification: 0/4 taskswitness segments: ...")."""
    import io
    import sys

    from workflow.run.executors import log_line

    class Recorder(io.StringIO):
        def __init__(self):
            super().__init__()
            self.writes = []

        def write(self, s):
            self.writes.append(s)
            return super().write(s)

    rec = Recorder()
    monkeypatch.setattr(sys, "stderr", rec)
    log_line("witness segments: 0/8 tasks")
    log_line("falsification: 0/4 tasks")
    assert rec.writes == ["witness segments: 0/8 tasks\n", "falsification: 0/4 tasks\n"]
