"""Straight-line programs of a traced model: expressions, and the small linear systems a model solves with
``m.solve(A, b)`` (a mass matrix M(q) q̈ = τ − C q̇ − G), in the order they are needed.

A :class:`Solve` stands for q = A⁻¹ b, its result a vector of symbols that later expressions use. Derivatives
come by implicit differentiation, never a symbolic inverse: with the residual R = A q − b (q held as symbols),

    dq/dz = −A⁻¹ (∂R/∂z + Σ_j ∂R/∂q_j dq_j/dz)       (the sum over the solves before it),

so a :class:`JacobianSolve` reuses its solve's factorisation for the columns dq/dz, and a total derivative of
any expression e is ∂e/∂z + Σ_k ∂e/∂q_k dq_k/dz (:func:`total_jacobian`). A :class:`Program` lists its steps
and its outputs; :func:`numpy_program` evaluates one batched with NumPy (``np.linalg.solve`` per point), and
:mod:`sts_core.modelling.codegen` prints one as numba code (Gaussian elimination with partial pivoting, written
out on scalars).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter


@dataclass(frozen=True, eq=False)
class Solve:
    """q = A⁻¹ b: ``q`` the result's symbols (n,), A (n × n) and b (n × 1) expressions of what precedes it."""

    q: tuple[sp.Symbol, ...]
    A: sp.Matrix
    b: sp.Matrix

    @property
    def n(self) -> int:
        return len(self.q)

    @property
    def residual(self) -> sp.Matrix:
        return self.A * sp.Matrix(self.q) - self.b


@dataclass(frozen=True, eq=False)
class JacobianSolve:
    """dq/dz of ``solve`` for the columns z: D = −A⁻¹ RZ, ``RZ`` (n × m) expressions (∂R/∂z + Σ_j ∂R/∂q_j D_j),
    ``D`` the result's symbols (n × m, row-major)."""

    solve: Solve
    RZ: sp.Matrix
    D: tuple[tuple[sp.Symbol, ...], ...]


@dataclass(frozen=True, eq=False)
class Program:
    """Steps (solves and Jacobian solves, in order) then ``outputs``, expressions of the ``arguments`` and of
    the steps' symbols."""

    arguments: tuple[sp.Symbol, ...]
    steps: tuple[Solve | JacobianSolve, ...]
    outputs: tuple[sp.Expr, ...]

    @property
    def solves(self) -> tuple[Solve, ...]:
        return tuple(s for s in self.steps if isinstance(s, Solve))


def used_solves(solves: Sequence[Solve], exprs: Sequence[sp.Expr]) -> tuple[Solve, ...]:
    """The solves the expressions need, directly or through other solves, in their order."""
    needed: set[sp.Symbol] = set()
    for e in exprs:
        needed |= sp.sympify(e).free_symbols
    out = []
    for s in reversed(solves):
        if needed & set(s.q):
            out.append(s)
            needed |= s.A.free_symbols | s.b.free_symbols
    return tuple(reversed(out))


def value_program(arguments: Sequence[sp.Symbol], solves: Sequence[Solve], exprs: Sequence[sp.Expr]) -> Program:
    """The program computing ``exprs``: the solves they need, then the expressions."""
    return Program(tuple(arguments), used_solves(solves, exprs), tuple(sp.sympify(e) for e in exprs))


def jacobian_program(arguments: Sequence[sp.Symbol], solves: Sequence[Solve], exprs: Sequence[sp.Expr],
                     wrt: Sequence[sp.Symbol], values: bool = True) -> Program:
    """The program computing (``exprs`` if ``values``, then) their total Jacobian d exprs / d wrt, row-major:
    the solves, the Jacobian solves of each (implicit differentiation), the derivatives."""
    exprs = [sp.sympify(e) for e in exprs]
    wrt = list(wrt)
    needed = used_solves(solves, exprs)
    steps: list = []
    D: dict[int, sp.Matrix] = {}  # solve k → its dq/dz (n × m) as symbols
    for k, s in enumerate(needed):
        R = s.residual
        RZ = R.jacobian(wrt)
        for j in range(k):
            dR = R.jacobian(list(needed[j].q))
            if any(v != 0 for v in dR):
                RZ = RZ + dR * D[j]
        symbols = tuple(tuple(sp.Symbol(f"D{k}_{r}_{c}", real=True) for c in range(len(wrt))) for r in range(s.n))
        D[k] = sp.Matrix(symbols)
        steps.append(s)
        steps.append(JacobianSolve(s, RZ, symbols))
    out = list(exprs) if values else []
    for e in exprs:
        row = sp.Matrix([e]).jacobian(wrt)
        for k, s in enumerate(needed):
            dq = sp.Matrix([e]).jacobian(list(s.q))
            if any(v != 0 for v in dq):
                row = row + dq * D[k]
        out += list(row)
    return Program(tuple(arguments), tuple(steps), tuple(_printable(e) for e in out))


def _printable(e: sp.Expr) -> sp.Expr:
    """Heaviside, Max and Min (from derivatives of Max, Min, Abs) as Piecewise, which every printer writes;
    DiracDelta (from the derivative of sign) as 0, its value wherever it is defined: the derivative almost
    everywhere, as that of a ``where`` is its branch's."""
    e = sp.sympify(e)
    if e.has(sp.DiracDelta):
        e = e.replace(sp.DiracDelta, lambda *_: sp.S.Zero)
    return e.rewrite(sp.Piecewise) if e.has(sp.Heaviside, sp.Max, sp.Min) else e


# ----------------------------------------------------------------------------------------------
# NumPy


def select(conditions: list, values: list) -> np.ndarray:
    """Piecewise: the value of the first condition that holds, elementwise (NaN where none does); scalars
    and arrays alike (numpy.select takes arrays only)."""
    shape = np.broadcast_shapes(*(np.shape(c) for c in conditions), *(np.shape(v) for v in values))
    out = np.full(shape, np.nan)
    for c, v in reversed(list(zip(conditions, values))):
        out = np.where(c, v, out)
    return out


class _NumPyPrinter(NumPyPrinter):
    def _print_Piecewise(self, expr):
        conditions = ", ".join(self._print(c) for _, c in expr.args)
        values = ", ".join(self._print(v) for v, _ in expr.args)
        return f"_select([{conditions}], [{values}])"


def _lambdify(args: Sequence[sp.Symbol], exprs: Sequence[sp.Expr]) -> Callable[..., list]:
    return sp.lambdify(list(args), list(exprs), modules=[{"_select": select, "functools": functools}, "numpy"],
                       printer=_NumPyPrinter, cse=True)


def _stacked(values: Sequence, shape: tuple[int, ...]) -> np.ndarray:
    return np.stack([np.broadcast_to(np.asarray(v, dtype=float), shape) for v in values], axis=-1)


def numpy_program(program: Program) -> Callable[..., np.ndarray]:
    """f(*arguments) → the outputs stacked along a new last axis, every argument broadcasting against the others
    (constants included); each solve by ``np.linalg.solve`` at every point."""
    args = list(program.arguments)
    known: list[sp.Symbol] = list(args)
    plan = []
    for step in program.steps:
        if isinstance(step, Solve):
            fn = _lambdify(known, list(step.A) + list(step.b))
            plan.append(("solve", step, fn))
            known += list(step.q)
        else:
            fn = _lambdify(known, list(step.RZ))
            plan.append(("jacobian", step, fn))
            known += [s for row in step.D for s in row]
    final = _lambdify(known, list(program.outputs))

    def evaluate(*values) -> np.ndarray:
        values = list(values)
        A_of: dict[int, np.ndarray] = {}
        for kind, step, fn in plan:
            out = fn(*values)
            shape = np.broadcast_shapes(*(np.shape(v) for v in values), *(np.shape(o) for o in out))
            if kind == "solve":
                n = step.n
                M = _stacked(out, shape)
                A = M[..., :n * n].reshape(shape + (n, n))
                A_of[id(step)] = A
                q = np.linalg.solve(A, M[..., n * n:][..., None])[..., 0]
                values += [q[..., r] for r in range(n)]
            else:
                n, m = step.solve.n, len(step.D[0])
                RZ = _stacked(out, shape).reshape(shape + (n, m))
                A = np.broadcast_to(A_of[id(step.solve)], shape + (n, n))
                Dq = -np.linalg.solve(A, RZ)
                values += [Dq[..., r, c] for r in range(n) for c in range(m)]
        out = final(*values)
        shape = np.broadcast_shapes(*(np.shape(v) for v in values), *(np.shape(o) for o in out))
        return _stacked(out, shape)

    return evaluate
