"""The model's closed forms as batched NumPy functions: M, A_τ, b = A_τu − F and the Jacobians of
`eq:EulerLagrange`, ζ of `eq:zeta` and its Jacobians (`eq:dzetadx`, `eq:dzetadp`).

They are printed from the sympy expressions of :mod:`sts_core.systems.sts.model` (symbolic
differentiation and common-subexpression elimination) into ``_generated.py`` by
:mod:`sts_core.systems.sts.codegen`, and a test checks that the file is up to date: every formula still
exists in one place, and no process differentiates or lambdifies anything when it starts (that cost
1.2–1.6 s in each worker and in the client).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from . import _generated


class ClosedForm:
    """One generated function of batched columns → {output name: array (batch..., *shape)}; structural
    zeros stay zero. Complex columns give complex outputs (the accuracy check's complex step)."""

    def __init__(self, fn: Callable, shapes: dict[str, tuple[int, ...]]):
        self._fn, self.shapes = fn, shapes

    def __call__(self, *columns: np.ndarray) -> dict[str, np.ndarray]:
        batch = np.broadcast_shapes(*(np.shape(c) for c in columns))
        dtype = np.result_type(float, *columns)
        out = {name: np.zeros(batch + shape, dtype=dtype) for name, shape in self.shapes.items()}
        self._fn(*columns, *out.values())
        return out


def _closed_form(name: str) -> ClosedForm:
    return ClosedForm(getattr(_generated, f"closed_form_{name}"), _generated.SHAPES[name])


@lru_cache(maxsize=None)
def compiled_dynamics() -> ClosedForm:
    """M, b = A_τu − F, A_τ and the Jacobians of r(θ,θ̇,p,u,a) = A_τ u − F − M a in x and p, of the columns
    (θ, θ̇, p, u, a).

    With a = θ̈ = M⁻¹(A_τu − F), the implicit-function theorem gives ∂θ̈/∂q = M⁻¹ ∂r/∂q for
    q = x, p, and ∂θ̈/∂u = M⁻¹A_τ: exact Jacobians of f in `eq:EulerLagrange` without
    differentiating a matrix inverse.
    """
    return _closed_form("dynamics")


@lru_cache(maxsize=None)
def compiled_dynamics_values() -> ClosedForm:
    """M, A_τ and b = A_τu − F only (for simulations without sensitivities), of the columns (θ, θ̇, p, u)."""
    return _closed_form("dynamics_values")


@lru_cache(maxsize=None)
def compiled_com_map() -> ClosedForm:
    """ζ (`eq:zeta`) with its exact Jacobians ∂ζ/∂x (`eq:dzetadx`, 4×6) and ∂ζ/∂p (`eq:dzetadp`, 4×12)."""
    return _closed_form("com_map")


@lru_cache(maxsize=None)
def compiled_com_values() -> ClosedForm:
    """ζ (`eq:zeta`) only (the outputs of simulations without sensitivities)."""
    return _closed_form("com_values")
