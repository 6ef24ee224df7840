"""Run a list of tasks: a serial loop (the reference) or a Dask ``distributed`` client.

Both give bit-identical results (the tasks are deterministic); the tests check it.
"""

from __future__ import annotations

import contextlib
import sys
from typing import Any, Callable, Sequence


class SerialExecutor:
    """Every task in this process, in order; all cores go to each task's numba kernels."""

    threads: int | None = None

    def map(self, fn: Callable, args: Sequence[tuple], label: str = "") -> list[Any]:
        out = []
        for k, a in enumerate(args):
            out.append(fn(*a, threads=self.threads))
            if label and sys.stderr.isatty():
                print(f"\r{label}: {k + 1}/{len(args)}", end="", file=sys.stderr)
        if label and sys.stderr.isatty() and args:
            print(file=sys.stderr)
        return out

    def compute(self, *collections):
        import dask

        return dask.compute(*collections, scheduler="synchronous")


class DaskExecutor:
    """Tasks on a ``distributed`` cluster, with retries and the library's own progress bar."""

    def __init__(self, client, retries: int = 2, show_progress: bool = True):
        self.client = client
        self.retries = retries
        self.show_progress = show_progress

    @property
    def threads(self) -> int:
        return 1

    def map(self, fn: Callable, args: Sequence[tuple], label: str = "") -> list[Any]:
        from distributed import progress

        if not args:
            return []
        futures = [self.client.submit(fn, *a, threads=1, retries=self.retries, pure=False,
                                      key=f"{label or fn.__name__}-{k}-{id(args)}") for k, a in enumerate(args)]
        if self.show_progress and label:
            print(f"{label}:", file=sys.stderr)
            with contextlib.redirect_stdout(sys.stderr):  # the bar is for people; stdout stays data
                progress(futures, notebook=False)
            print(file=sys.stderr)
        return self.client.gather(futures)

    def compute(self, *collections):
        return self.client.compute(list(collections), sync=True)
