"""sts_core — pure numerics of sts-reach: the generic reachability engine (the problem description,
batched sensitivity integration, sampled bounds, Proposition 1, falsification, the refinement
loop, validation, a sound bound) and, under ``sts_core.systems``, the systems plugged into it
(``sts``: the paper's model; ``pendulum``). NumPy in, NumPy out; no I/O, no Dask."""

from .bounds import combine_bounds, sampled_bounds
from .description import Components, ProblemDescription
from .falsification import Falsification, LocalSearchResult, falsification_cost, falsify, local_search
from .overapprox import OverApproximation, distinct_vertices, over_approximate, proposition1, vertex_parameters
from .parameters import ParameterBox, latin_hypercube, uniform_samples
from .refinement import Found, Refinement, holdout_bound, refine
from .sensitivity import Solution, Status, integrate
from .system import ParametricSystem
from .validation import Containment, Witnesses, containment, witnesses

__all__ = [
    "Components",
    "Containment",
    "Falsification",
    "Found",
    "LocalSearchResult",
    "OverApproximation",
    "ParameterBox",
    "ParametricSystem",
    "ProblemDescription",
    "Refinement",
    "Solution",
    "Status",
    "Witnesses",
    "combine_bounds",
    "containment",
    "distinct_vertices",
    "falsification_cost",
    "falsify",
    "holdout_bound",
    "integrate",
    "latin_hypercube",
    "local_search",
    "over_approximate",
    "proposition1",
    "refine",
    "sampled_bounds",
    "uniform_samples",
    "vertex_parameters",
    "witnesses",
]
