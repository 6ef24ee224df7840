"""The batch workflow: the Dask task graph, the command line, configuration, report and benchmark.

What a notebook imports (loaded on first use, so that ``sts-reach --help`` stays quick):
``analyse`` runs an analysis and returns its results as an ``xarray.DataTree`` (``compare_pool``: a
pool of controller designs); ``open_results``
opens a finished store the same way; ``sensitivity`` returns its global sensitivity analysis (which
parameter matters, and when) as an ``xarray.Dataset``; ``report_from_store`` writes the report;
``RunConfig`` and ``ConfigError`` are the configuration.
"""

from importlib import import_module

_EXPORTS = {"analyse": "api", "compare_pool": "api", "open_results": "api", "run_record": "api", "as_config": "api",
            "RunConfig": "config", "ConfigError": "config", "report_from_store": "api",
            "sensitivity": "run.importance", "tune": "api"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'workflow' has no attribute {name!r}")
