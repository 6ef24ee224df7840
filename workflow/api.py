"""The Python entry points a notebook uses: run an analysis and get its results as an
``xarray.DataTree``, or open a finished store the same way.

    >>> from workflow import analyse, open_results
    >>> tree = analyse({"problem": {"system": "pendulum"}}, "pendulum.zarr", workers=2)
    >>> tree["falsified"].ds.x_upper.sel(state="theta")
"""

from __future__ import annotations

import json
import os
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Callable

import xarray as xr

from .config import RunConfig
from .run.executors import DaskExecutor, SerialExecutor, local_cluster
from .run.pipeline import RunRecord, run_analysis


def report_from_store(store_path: str | Path, out_dir: str | Path, **options: Any) -> list[Path]:
    """The report of a finished store of any kind, written into ``out_dir``; the paths of its files. A run's:
    :func:`workflow.report.report.run_report` (``options``: its own); a comparison's:
    :func:`~workflow.design.compare_report.comparison_report`; a search's: :func:`~workflow.design.tune_report.tune_report`."""
    from storage.store import store_attrs

    from .report.report import readable_store, run_report
    from .status import KINDS

    path = readable_store(store_path)
    kind = store_attrs(path).get("kind")
    if kind not in KINDS:
        return run_report(path, Path(out_dir), **options)
    from .design.compare_report import comparison_report
    from .design.tune_report import tune_report

    last, command = ("ranking", "sts-reach compare") if kind == "sts-reach comparison" else ("screen", kind)
    if not (path / last / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: the {KINDS[kind]} has not finished (no {last} group); run `{command}` again")
    return (comparison_report if kind == "sts-reach comparison" else tune_report)(path, Path(out_dir))


def as_config(config: RunConfig | dict | str | Path | None) -> RunConfig:
    """A RunConfig from a RunConfig, a dictionary of TOML sections, a TOML file path, or None (the paper's)."""
    if isinstance(config, RunConfig):
        return config
    if config is None or isinstance(config, dict):
        return RunConfig.from_dict(config)
    return RunConfig.from_file(config)


def analyse(config: RunConfig | dict | str | Path | None = None, store: str | Path = "sts-reach.zarr", *,
            client: Any = None, workers: int | None = None, serial: bool = False,
            log: Callable[[str], None] | None = None, show_progress: bool = False, verify: bool = False
            ) -> xr.DataTree:
    """Run (or resume) the analysis of ``config`` into ``store`` and return every group as a DataTree;
    ``verify``: read every stored chunk and derived group back first and compute again what is damaged.

    Where it runs: a given ``distributed.Client``; ``serial=True`` in this process (no Dask); else a
    local cluster of ``workers`` processes (default: one per core) on 127.0.0.1, closed afterwards.
    """
    cfg = as_config(config)
    with _executor(client, workers, serial, show_progress) as (executor, _):
        run_analysis(cfg, store, executor, log=log or (lambda _m: None), verify=verify)
    return open_results(store)


@contextmanager
def _executor(client: Any, workers: int | None, serial: bool, show_progress: bool):
    """(executor, the same without progress output): serial, a given client, or a local cluster closed after."""
    if serial and client is not None:
        raise ValueError("serial: give either a client or serial=True, not both")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers: need a positive whole number of workers, got {workers!r}")
    with ExitStack() as stack:
        if serial:
            yield SerialExecutor(), None
            return
        if client is None:
            from distributed import Client

            cluster = stack.enter_context(local_cluster(workers or os.cpu_count() or 1))
            client = stack.enter_context(Client(cluster))
        yield DaskExecutor(client, show_progress=show_progress), DaskExecutor(client, show_progress=False)


def compare_pool(pool: str | Path | None = None, store: str | Path = "sts-reach-compare.zarr", *,
                 config: RunConfig | dict | str | Path | None = None, client: Any = None, workers: int | None = None,
                 serial: bool = False, log: Callable[[str], None] | None = None) -> xr.DataTree:
    """Run (or resume) the comparison of a pool of designs (a TOML file; default: the shipped pool) on
    the run configuration ``config`` (the pool's ``[run]`` on top) into ``store``; the store as a DataTree
    (``bounds``, ``hull``, ``ranking`` with a ``controller`` dimension; every design under ``designs``)."""
    from .design.compare import run_comparison
    from .design.pool import load_pool

    loaded = load_pool(pool, as_config(config) if config is not None else None)
    with _executor(client, workers, serial, False) as (executor, quiet):
        run_comparison(loaded, store, executor, log=log or (lambda _m: None), quiet_executor=quiet)
    return open_results(store)


def tune(search: str | Path | dict | None = None, store: str | Path = "sts-reach-tune.zarr", *,
         config: RunConfig | dict | str | Path | None = None, designs: int | None = None, client: Any = None,
         workers: int | None = None, serial: bool = False, log: Callable[[str], None] | None = None) -> xr.DataTree:
    """Run (or resume) a search over the LQR's weights (a TOML file or its tables; default: the shipped
    search) into ``store``; its root groups as a DataTree: ``screen`` (dimension ``design``: the weights, the
    score at each stage, each metric) and the confirmation's ``bounds``, ``hull`` and ``ranking`` (dimension
    ``controller``, as :func:`compare_pool`'s). Each design's own store: ``open_results(store/"designs"/key)``."""
    from dataclasses import replace

    from .design.tune import ROOT_GROUPS, load_search, run_tune, search_from_tables

    found = search_from_tables(search) if isinstance(search, dict) else load_search(search)
    if designs is not None:
        found = replace(found, designs=designs)
    with _executor(client, workers, serial, False) as (executor, quiet):
        run_tune(found, store, executor, log=log or (lambda _m: None), quiet_executor=quiet,
                 base=as_config(config) if config is not None else None)
    return xr.DataTree.from_dict({g: xr.open_zarr(Path(store), group=g, consolidated=False) for g in ROOT_GROUPS})


def open_results(store: str | Path) -> xr.DataTree:
    """A finished (or partial) store as a lazy DataTree: one node per group (``reference``, ``samples``,
    ``bounds``, ``falsified``, …; a comparison store: ``bounds``, ``hull``, ``ranking``, ``designs``);
    each sample group's completion record is its child ``completion``."""
    path = Path(store)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    return xr.open_datatree(path, engine="zarr", consolidated=False)


def run_record(tree: xr.DataTree) -> dict:
    """The refinement's record of a results tree (rounds, witnesses, holdout bound), as a dictionary."""
    if "falsified" not in tree.children:
        raise KeyError("falsified: the refinement did not run for this store")
    return json.loads(tree["falsified"].attrs["record"])


__all__ = ["RunRecord", "analyse", "as_config", "compare_pool", "open_results", "run_record", "tune"]
