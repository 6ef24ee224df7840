"""A model's closed loop as a :class:`~sts_core.system.ParametricSystem` and its problem description.

The NumPy path (``rhs``, ``rhs_and_jacobians``, the static maps) is sympy's lambdify of the traced
equations; given a module of kernels (:func:`sts_core.modelling.codegen.kernel_source`, imported by the
caller), the integrator runs compiled (``compiled_stages``, ``compiled_schedule``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from types import ModuleType
from typing import Any

import numpy as np

from ..description import ProblemDescription
from ..sensitivity import Status, integrate
from . import schedule as sched_mod
from .codegen import numpy_function
from .equations import Equations


@dataclass(frozen=True, eq=False)
class SymbolicSystem:
    """ẋ = φ(t, x, p) of a traced model; ``kernels``: its generated module of numba kernels, or None."""

    equations: Equations
    kernels: ModuleType | None = None
    _fns: dict = field(default_factory=dict, repr=False)

    @property
    def n_x(self) -> int:
        return len(self.equations.x)

    @property
    def n_p(self) -> int:
        return len(self.equations.p)

    @property
    def x0(self) -> np.ndarray:
        return self.equations.declarations.x0

    @cached_property
    def _data(self) -> np.ndarray:
        return sched_mod.pack(self.equations.declarations.signals)

    def stage_schedule(self, t: np.ndarray) -> np.ndarray:
        """Rows [t, s...] at the times t, (n, 1 + n_s) (:mod:`sts_core.modelling.schedule`)."""
        t = np.ascontiguousarray(np.atleast_1d(t), dtype=float)
        out = np.empty((t.size, sched_mod.row_width(self.equations.declarations.signals)))
        sched_mod.rows(t, self._data, out)
        return out

    def schedule(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(t, s_0, s_1, ...) at an array of times, each with the time axis in front."""
        rows = self.stage_schedule(t)
        return tuple(rows[:, j].reshape(np.shape(t)) for j in range(rows.shape[1]))

    def _fn(self, name: str, exprs_of) -> Any:
        if name not in self._fns:
            self._fns[name] = numpy_function(self.equations, exprs_of(self.equations))
        return self._fns[name]

    def _args(self, sched, x: np.ndarray, p: np.ndarray) -> tuple:
        return (sched[0], *(x[..., k] for k in range(self.n_x)), *(p[..., k] for k in range(self.n_p)), *sched[1:])

    def rhs(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """φ(t, x, p) for a batch x (n, n_x), p (n, n_p) at one time slice of the schedule."""
        return self._fn("phi", lambda e: list(e.phi))(*self._args(sched, x, p))

    def rhs_and_jacobians(self, sched, x: np.ndarray, p: np.ndarray):
        """φ, ∂φ/∂x (n, n_x, n_x), ∂φ/∂p (n, n_x, n_p), exact (`eq:sensitivity system`)."""
        n, n_x, n_p = len(x), self.n_x, self.n_p
        v = self._fn("phi_jac", lambda e: list(e.phi) + list(e.derived["phi_x"]) + list(e.derived["phi_p"]))(
            *self._args(sched, x, p))
        v = np.broadcast_to(v, (n, v.shape[-1]))
        return v[:, :n_x], v[:, n_x:n_x + n_x * n_x].reshape(n, n_x, n_x), v[:, n_x + n_x * n_x:].reshape(n, n_x, n_p)

    @property
    def compiled_stages(self):
        """(φ, [φ; vec(Ṡ)]) as C callbacks of the compiled integrator, when the kernels are given."""
        if self.kernels is None:
            return None
        from numba import cfunc

        from ..sensitivity import STAGE_RHS

        if "stages" not in self._fns:
            self._fns["stages"] = (cfunc(STAGE_RHS, cache=True)(self.kernels.stage_rhs),
                                   cfunc(STAGE_RHS, cache=True)(self.kernels.stage_sensitivity_rhs))
        return self._fns["stages"]

    @property
    def compiled_schedule(self):
        if self.kernels is None:
            return None
        return sched_mod.callback(), self._data, sched_mod.row_width(self.equations.declarations.signals)


@dataclass(frozen=True, eq=False)
class _Maps:
    """The static maps on the grid t_eval: x (k, T, n_x), S^x (k, T, n_x, n_p), p (k, n_p)."""

    system: SymbolicSystem
    t: np.ndarray

    @cached_property
    def _sched(self) -> tuple[np.ndarray, ...]:
        return self.system.schedule(self.t)

    def _args(self, x: np.ndarray, p: np.ndarray) -> tuple:
        return self.system._args(self._sched, x, np.asarray(p)[:, None, :])

    def _matrix(self, name: str, x, p, rows: int, cols: int) -> np.ndarray:
        v = self.system._fn(name, lambda e: list(e.derived[name]))(*self._args(x, p))
        return np.broadcast_to(v, x.shape[:2] + (rows * cols,)).reshape(x.shape[:2] + (rows, cols))

    def outputs(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """y = ζ(t, x, K(t, x, p), p) (`eq:static system y`), (k, T, n_y)."""
        v = self.system._fn("zeta", lambda e: list(e.zeta))(*self._args(x, p))
        return np.broadcast_to(v, x.shape[:2] + (v.shape[-1],)).copy()

    def inputs(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """u = K(t, x, p) (`eq:static system u`), (k, T, n_u)."""
        v = self.system._fn("u", lambda e: list(e.u))(*self._args(x, p))
        return np.broadcast_to(v, x.shape[:2] + (v.shape[-1],)).copy()

    def output_sensitivity(self, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """S^y = ∂ζ/∂x S^x + ∂ζ/∂p (`eq:sensitivity y`), (k, T, n_y, n_p)."""
        n_y, n_x, n_p = len(self.system.equations.zeta), self.system.n_x, self.system.n_p
        return self._matrix("zeta_x", x, p, n_y, n_x) @ S_x + self._matrix("zeta_p", x, p, n_y, n_p)

    def input_sensitivity(self, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """S^u = ∂K/∂x S^x + ∂K/∂p (`eq:sensitivity u reduced`), (k, T, n_u, n_p)."""
        n_u, n_x, n_p = len(self.system.equations.u), self.system.n_x, self.system.n_p
        return self._matrix("u_x", x, p, n_u, n_x) @ S_x + self._matrix("u_p", x, p, n_u, n_p)


def model_description(eq: Equations, kernels: ModuleType | None = None, rtol: float = 1e-8,
                      atol: float = 1e-10) -> ProblemDescription:
    """The problem description of a traced model: its names and units, box, time grid, closed loop and
    static maps; the reference is the closed loop integrated at the nominal parameters."""
    d = eq.declarations
    system = SymbolicSystem(eq, kernels)
    maps = _Maps(system, d.t_eval)
    nominal = d.box.nominal[None, :]
    sol = integrate(system, nominal, d.t_eval, sensitivities=False, rtol=rtol, atol=atol)
    if sol.status[0] != Status.SUCCESS:
        raise ValueError(f"parameters: the closed loop at the nominal parameters fails to integrate "
                         f"({Status(sol.status[0]).name.lower().replace('_', ' ')})")
    return ProblemDescription(
        name=d.name, title=d.title, parameters=d.parameters, states=d.states, outputs=d.outputs, inputs=d.inputs,
        box=d.box, t_eval=d.t_eval, system=system, output_map=maps.outputs, output_sensitivity=maps.output_sensitivity,
        input_map=maps.inputs, input_sensitivity=maps.input_sensitivity,
        reference={"x_hat": sol.x[0], "y_hat": maps.outputs(sol.x, nominal)[0], "u_hat": maps.inputs(sol.x, nominal)[0]},
        claims=None, requirements=d.requirements, rtol=rtol, atol=atol)
