"""sts_core — pure numerics of sts-reach: the generic reachability engine (the problem description,
batched sensitivity integration, sampled bounds, Proposition 1, falsification, the refinement
loop, validation, a sound bound) and, under ``sts_core.systems``, the systems plugged into it
(``sts``: the paper's model; ``pendulum``). NumPy in, NumPy out; no I/O, no Dask.

The names below are loaded on first use (PEP 562), so that importing one module (the store's schema
reads :mod:`.description`) does not import the whole engine and SciPy's optimisers with it.
"""

from importlib import import_module

_EXPORTS = {
    "Components": "description",
    "Containment": "validation",
    "Falsification": "falsification",
    "Found": "refinement",
    "LocalSearchResult": "falsification",
    "OverApproximation": "overapprox",
    "ParameterBox": "parameters",
    "ParametricSystem": "system",
    "ProblemDescription": "description",
    "Refinement": "refinement",
    "Solution": "sensitivity",
    "Status": "sensitivity",
    "Witnesses": "validation",
    "combine_bounds": "bounds",
    "containment": "validation",
    "distinct_vertices": "overapprox",
    "falsification_cost": "falsification",
    "falsify": "falsification",
    "holdout_bound": "refinement",
    "integrate": "sensitivity",
    "latin_hypercube": "parameters",
    "local_search": "falsification",
    "over_approximate": "overapprox",
    "proposition1": "overapprox",
    "refine": "refinement",
    "sampled_bounds": "bounds",
    "uniform_samples": "parameters",
    "vertex_parameters": "overapprox",
    "witnesses": "validation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'sts_core' has no attribute {name!r}")
