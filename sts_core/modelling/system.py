"""A model's closed loop as a :class:`~sts_core.system.ParametricSystem` and its problem description.

The NumPy path (``rhs``, ``rhs_and_jacobians``, the static maps, the initial state) evaluates the traced
equations' programs (:mod:`sts_core.modelling.program`, batched, the solves by ``np.linalg.solve``); given a
module of kernels (:func:`sts_core.modelling.codegen.kernel_source`, imported by the caller), the integrator
runs compiled (``compiled_stages``, ``compiled_schedule``). The schedule rows are [t, s..., d...]: the
signals' values, then the design variables' (:mod:`sts_core.modelling.schedule`).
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
from .program import jacobian_program, numpy_program, value_program


@dataclass(frozen=True, eq=False)
class SymbolicSystem:
    """ẋ = φ(t, x, p) of a traced model, from x(t0) = x0(p); ``kernels``: its generated module of numba kernels,
    or None."""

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
        """x(t0) at the nominal parameters."""
        return self.initial_state(self.equations.declarations.box.nominal[None, :])[0][0]

    def initial_state(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x(t0) (n, n_x) and S(t0) = ∂x0/∂p (n, n_x, n_p) of every row of p (n, n_p): the model's x0 and its
        exact derivative (zero for an initial state given as numbers)."""
        p = np.atleast_2d(np.asarray(p, dtype=float))
        v = self._fn("x0", lambda e: value_program(e.p, (), list(e.x0)))(*p.T)
        J = self._fn("x0_p", lambda e: jacobian_program(e.p, (), list(e.x0), e.p, values=False))(*p.T)
        n = len(p)
        return (np.broadcast_to(v, (n, self.n_x)).copy(),
                np.broadcast_to(J, (n, self.n_x * self.n_p)).reshape(n, self.n_x, self.n_p).copy())

    @cached_property
    def _constants(self) -> np.ndarray:
        d = self.equations.declarations
        return np.array([v for var in d.design if var.kind == "constant" for v in d.value(var.name)], dtype=float)

    @cached_property
    def _data(self) -> np.ndarray:
        return sched_mod.pack(self.equations.declarations.all_signals, self._constants)

    @property
    def _row_width(self) -> int:
        return sched_mod.row_width(self.equations.declarations.all_signals, len(self._constants))

    def reference_motion(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """The model's reference (``reference_motion(t, m)``) at the times t: name → values (len(t),); {} without one."""
        e = self.equations
        if not e.reference:
            return {}
        names = list(e.reference)
        rows = self.stage_schedule(t)[:, :1 + len(e.s)]
        v = numpy_program(value_program((e.t, *e.s), (), [e.reference[n] for n in names]))(*rows.T)
        v = np.broadcast_to(v, (len(rows), len(names)))
        return {n: v[:, k].copy() for k, n in enumerate(names)}

    def stage_schedule(self, t: np.ndarray) -> np.ndarray:
        """Rows [t, s..., d...] at the times t (any shape, flattened), (n, 1 + n_s + n_d)
        (:mod:`sts_core.modelling.schedule`)."""
        t = np.ascontiguousarray(np.ravel(t), dtype=float)
        out = np.empty((t.size, self._row_width))
        sched_mod.rows(t, self._data, out)
        return out

    def schedule(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(t, s_0, ..., d_0, ...) at an array of times, each with the time axis in front."""
        rows = self.stage_schedule(t)
        return tuple(rows[:, j].reshape(np.shape(t)) for j in range(rows.shape[1]))

    def _fn(self, name: str, program_of) -> Any:
        if name not in self._fns:
            self._fns[name] = numpy_program(program_of(self.equations))
        return self._fns[name]

    def _args(self, sched, x: np.ndarray, p: np.ndarray) -> tuple:
        return (sched[0], *(x[..., k] for k in range(self.n_x)), *(p[..., k] for k in range(self.n_p)), *sched[1:])

    def rhs(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """φ(t, x, p) for a batch x (n, n_x), p (n, n_p) at one time slice of the schedule."""
        return self._fn("phi", lambda e: e.values(list(e.phi)))(*self._args(sched, x, p))

    def rhs_and_jacobians(self, sched, x: np.ndarray, p: np.ndarray):
        """φ, dφ/dx (n, n_x, n_x), dφ/dp (n, n_x, n_p), exact (`eq:sensitivity system`)."""
        n, n_x, n_p = len(x), self.n_x, self.n_p
        args = self._args(sched, x, p)
        f = np.broadcast_to(self._fn("phi", lambda e: e.values(list(e.phi)))(*args), (n, n_x))  # as rhs: the same bits
        v = self._fn("jac", lambda e: e.jacobian(list(e.phi), (*e.x, *e.p), values=False))(*args)
        J = np.broadcast_to(v, (n, v.shape[-1])).reshape(n, n_x, n_x + n_p)
        return f, J[:, :, :n_x], J[:, :, n_x:]

    @property
    def compiled_stages(self):
        """(φ, [φ; vec(Ṡ)]) as C callbacks of the compiled integrator, when the kernels are given."""
        if self.kernels is None:
            return None
        from numba import cfunc

        from ..sensitivity import STAGE_RHS

        # on the module: every system of the same structure (another box, other design values) shares them
        stages = getattr(self.kernels, "_compiled_stages", None)
        if stages is None:
            stages = (cfunc(STAGE_RHS, cache=True)(self.kernels.stage_rhs),
                      cfunc(STAGE_RHS, cache=True)(self.kernels.stage_sensitivity_rhs))
            self.kernels._compiled_stages = stages
        return stages

    @property
    def compiled_schedule(self):
        if self.kernels is None:
            return None
        return sched_mod.callback(), self._data, self._row_width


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

    def _value(self, name: str, x, p) -> np.ndarray:
        v = self.system._fn(name, lambda e: e.values(list(getattr(e, name))))(*self._args(x, p))
        return np.broadcast_to(v, x.shape[:2] + (v.shape[-1],)).copy()

    def _sensitivity(self, name: str, x, S_x, p) -> np.ndarray:
        """S^v = dv/dx S^x + dv/dp of the column ``name`` (ζ or u)."""
        e = self.system.equations
        n_v, n_x, n_p = len(getattr(e, name)), self.system.n_x, self.system.n_p
        v = self.system._fn(f"{name}_jac", lambda e: e.jacobian(list(getattr(e, name)), (*e.x, *e.p), values=False))(
            *self._args(x, p))
        J = np.broadcast_to(v, x.shape[:2] + (v.shape[-1],)).reshape(x.shape[:2] + (n_v, n_x + n_p))
        return J[..., :n_x] @ S_x + J[..., n_x:]

    def outputs(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """y = ζ(t, x, K(t, x, p), p) (`eq:static system y`), (k, T, n_y)."""
        return self._value("zeta", x, p)

    def inputs(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """u = K(t, x, p) (`eq:static system u`), (k, T, n_u)."""
        return self._value("u", x, p)

    def output_sensitivity(self, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """S^y = dζ/dx S^x + dζ/dp (`eq:sensitivity y`), (k, T, n_y, n_p)."""
        return self._sensitivity("zeta", x, S_x, p)

    def input_sensitivity(self, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """S^u = dK/dx S^x + dK/dp (`eq:sensitivity u reduced`), (k, T, n_u, n_p)."""
        return self._sensitivity("u", x, S_x, p)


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
        extra_reference=_reference_arrays(system, d), claims=None, requirements=d.requirements, rtol=rtol, atol=atol)


def _reference_arrays(system: SymbolicSystem, d: Any) -> dict[str, tuple]:
    """The model's reference as the reference group's x_ref, y_ref, u_ref (time, component): NaN where it gives
    none; only those of which it gives a component."""
    values = system.reference_motion(d.t_eval)
    out = {}
    for sym, dim, comps in (("x", "state", d.states), ("y", "output", d.outputs), ("u", "input", d.inputs)):
        if any(n in values for n in comps.names):
            a = np.full((len(d.t_eval), len(comps.names)), np.nan)
            for k, n in enumerate(comps.names):
                if n in values:
                    a[:, k] = values[n]
            out[f"{sym}_ref"] = (("time", dim), a, f"{dim} units",
                                 f"the model's reference {dim}s (reference_motion(t, m); NaN where it gives none)")
    return out


__all__ = ["SymbolicSystem", "model_description", "numpy_function"]
