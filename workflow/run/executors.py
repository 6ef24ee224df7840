"""Run a list of tasks: a serial loop (the reference) or a Dask ``distributed`` client.

Both give bit-identical results (the tasks are deterministic); the tests check it.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Iterable, Sequence


class SerialExecutor:
    """Every task in this process, in order; all cores go to each task's numba kernels."""

    threads: int | None = None
    show_progress: bool = True  # False: no progress lines (a task that runs a design's whole analysis)

    def map(self, fn: Callable, args: Iterable[tuple], label: str = "") -> list[Any]:
        args, out = list(args), []
        label = label if self.show_progress else ""
        tty = sys.stderr.isatty()
        if label and args and not tty:
            log_line(f"{label}: 0/{len(args)} tasks")
        for k, a in enumerate(args):
            out.append(fn(*a, threads=self.threads))
            if label and tty:
                print(f"\r{label}: {k + 1}/{len(args)}", end="", file=sys.stderr)
            elif label and 10 * (k + 1) // len(args) > 10 * k // len(args):  # one line per tenth
                log_line(f"{label}: {k + 1}/{len(args)} tasks ({10 * (10 * (k + 1) // len(args))} %)")
        if label and tty and args:
            print(file=sys.stderr)
        return out

    def compute(self, *collections):
        import dask

        return dask.compute(*collections, scheduler="synchronous")

    def together(self, thunks: Sequence[Callable[[], Any]]) -> list[Any]:
        """Each thunk's result, in order; here one after the other."""
        return [thunk() for thunk in thunks]

    def warm_up(self, fn: Callable, *args, share: bool = False) -> None:
        """Nothing: this process runs every task (see :meth:`DaskExecutor.warm_up`)."""

    def submit(self, fn: Callable, *args) -> Any:
        """fn(*args) as a handle for :meth:`result`; here computed at once."""
        return fn(*args, threads=self.threads)

    def result(self, handle: Any) -> Any:
        return handle


# what a worker of a run imports (measured: the modules new in a worker after a default run), and what
# it imports to draw the report's figures (a pickled Figure, drawn by Agg into a PNG)
WORKER_MODULES = ("workflow.run.tasks", "workflow.run.pipeline", "workflow.report.summary", "scipy.interpolate")
DRAWING_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "PIL.PngImagePlugin")


def start_worker_server(drawing: bool = False) -> bool:
    """Start, now, the process that :func:`local_cluster`'s workers will be forked from, which imports
    :data:`WORKER_MODULES` (and, with ``drawing``, :data:`DRAWING_MODULES`) once, for all of them: ~3 s
    of CPU on a core this process leaves idle while it reads its configuration, where each worker would
    otherwise import them itself once started. False where the platform has no forkserver (Windows)."""
    import multiprocessing
    import multiprocessing.forkserver
    import os

    import dask.config
    import distributed  # noqa: F401  (its configuration's defaults)

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    multiprocessing.forkserver.set_forkserver_preload(
        ["distributed", *WORKER_MODULES] + (list(DRAWING_MODULES) if drawing else []) + ["workflow.run.fork_server"])
    # the environment a nanny gives the workers it spawns (one BLAS thread, a common hash seed), in place
    # before the server's imports, which the forked workers inherit
    environ = {"PYTHONHASHSEED": "6640",  # distributed's seed, unless the user set one
               **{k: str(v) for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()}}
    added = {k: v for k, v in environ.items() if k not in os.environ}
    os.environ.update(added)
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        for k in added:
            del os.environ[k]
    return True


def local_cluster(n_workers: int, *, dashboard: bool = False):
    """A ``LocalCluster`` of ``n_workers`` one-thread worker processes on 127.0.0.1, forked from the
    process of :func:`start_worker_server` (started here if it is not running). A worker that the nanny
    restarts after a crash is spawned, as by default (the method is set for this call only, not for the
    caller's other clusters)."""
    import dask
    from distributed import LocalCluster

    kwargs = dict(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                  dashboard_address="127.0.0.1:0" if dashboard else None)
    if not start_worker_server():
        return LocalCluster(**kwargs)
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        return LocalCluster(**kwargs)


def log_line(text: str) -> None:
    """One line on stderr in one write, whole beside the lines of other threads (print writes the newline apart)."""
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def log_progress(futures: list, label: str) -> None:
    """Progress for a log file or a batch job (stderr not a terminal): one line when the phase starts
    and one per tenth of its tasks, no carriage returns."""
    from distributed import as_completed

    n = len(futures)
    log_line(f"{label}: 0/{n} tasks")
    tenth = 0
    for k, _ in enumerate(as_completed(futures), start=1):
        if 10 * k // n > tenth:
            tenth = 10 * k // n
            log_line(f"{label}: {k}/{n} tasks ({10 * tenth} %)")


class DaskExecutor:
    """Tasks on a ``distributed`` cluster, with retries and the library's own progress bar."""

    def __init__(self, client, retries: int = 2, show_progress: bool = True):
        self.client = client
        self.retries = retries
        self.show_progress = show_progress
        self._threads: int | None = None  # the cluster's worker threads (waiting), once asked

    @property
    def threads(self) -> int:
        return 1

    def map(self, fn: Callable, args: Iterable[tuple], label: str = "") -> list[Any]:
        """fn(*a) for each ``a`` of ``args``, in order; each task is submitted as ``args`` yields it (a
        generator may prepare the next ones while the first run)."""
        from distributed import progress

        batch = uuid.uuid4().hex  # keys unique to this call: a finished call's keys are never reused
        futures = [self.client.submit(fn, *a, threads=1, retries=self.retries, pure=False,
                                      key=f"{label or fn.__name__}-{k}-{batch}") for k, a in enumerate(args)]
        if not futures:
            return []
        bar = threading.current_thread() is threading.main_thread()  # one bar at a time: see together()
        if self.show_progress and label and bar and sys.stderr.isatty():
            print(f"{label}:", file=sys.stderr)
            with contextlib.redirect_stdout(sys.stderr):  # the bar is for people; stdout stays data
                progress(futures, notebook=False)
            print(file=sys.stderr)
        elif self.show_progress and label:
            log_progress(futures, label)
        return self.client.gather(futures)

    def compute(self, *collections):
        return self.client.compute(list(collections), sync=True)

    def together(self, thunks: Sequence[Callable[[], Any]]) -> list[Any]:
        """Each thunk's result, in order, the thunks run at once in threads of this client, so that the
        tasks they submit share the cluster (progress then comes as lines, not bars)."""
        if len(thunks) < 2:
            return [thunk() for thunk in thunks]
        with ThreadPoolExecutor(len(thunks), thread_name_prefix="sts-reach-together") as pool:
            return list(pool.map(lambda thunk: thunk(), thunks))

    def warm_up(self, fn: Callable, *args, share: bool = False) -> None:
        """fn(*args) once on every worker, now, not waited for: imports and per-process caches made while
        this process prepares the next phase; with ``share``, fn(*args, part=i, parts=n) on the i-th of n
        workers (work they split among themselves). A failure here is not reported (the real tasks report it)."""
        from distributed import fire_and_forget

        # large arguments (a configuration sent whole) go to every worker once, not inside each task
        args = tuple(self.client.scatter(a, broadcast=True, hash=False) if isinstance(a, bytes) and len(a) > 2**20
                     else a for a in args)
        workers = list(self.client.scheduler_info()["workers"])
        for i, worker in enumerate(workers):
            kwargs = {"part": i, "parts": len(workers)} if share else {}
            fire_and_forget(self.client.submit(fn, *args, **kwargs, workers=[worker], allow_other_workers=False,
                                               pure=False, key=f"warm-up-{fn.__name__}-{uuid.uuid4().hex}"))

    def submit(self, fn: Callable, *args) -> Any:
        """fn(*args) as one task on the cluster, running while this process goes on; :meth:`result` waits."""
        return self.client.submit(fn, *args, threads=1, retries=self.retries, pure=False,
                                  key=f"{fn.__name__}-{uuid.uuid4().hex}")

    def result(self, handle: Any) -> Any:
        return handle.result()

    def waiting(self, handles: Sequence[Any]) -> list[int]:
        """The positions in ``handles`` (submitted in that order) of the tasks queued behind one per worker
        thread: those not done beyond the first ``threads`` (the cluster runs them in order)."""
        if self._threads is None:
            self._threads = sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values())
        return [k for k, h in enumerate(handles) if not h.done()][self._threads:]
