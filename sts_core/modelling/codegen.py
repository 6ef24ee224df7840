"""The traced equations as code: NumPy functions (batched, :func:`sts_core.modelling.program.numpy_program`) and
the source of a module of numba kernels, the closed loop's and the sensitivity system's batch right-hand
sides as the C callbacks of the compiled integrator (:data:`sts_core.sensitivity.STAGE_RHS`). The source is
text, keyed by the equations' structure alone (the numbers a model is run with, its box, its tabulated
signals and its design variables, travel as data): where it is written and imported (and numba's cache kept)
is the caller's business.

Each program (:mod:`sts_core.modelling.program`) is printed as one straight-line function of a sample's
scalars: its common subexpressions (sympy's cse) placed where their symbols exist, each ``m.solve`` as Gaussian
elimination with partial pivoting written out on scalars (the row swaps as recorded flags, so that the
Jacobian's columns reuse the factorisation), so that the model's terms stay in registers.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from .equations import Equations
from .program import JacobianSolve, Program, Solve, numpy_program


def numpy_function(eq: Equations, exprs: list[sp.Expr]) -> Callable[..., np.ndarray]:
    """f(t, x..., p..., s..., d...) → the stacked values of ``exprs`` along a new last axis, every argument
    broadcasting against the others (constants included); the model's solves as they need them."""
    return numpy_program(eq.values(exprs))


_PRINTER = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})  # math.*, a if c else b


def _p(e) -> str:
    return _PRINTER.doprint(e)


def _gauss(k: int, n: int, A: list[str], b: list[str], q: tuple[sp.Symbol, ...], indent: str) -> list[str]:
    """Lines solving A q = b (A row-major, n × n) by Gaussian elimination with partial pivoting; the pivot flags
    ``g{k}_{c}_{r}``, multipliers ``l{k}_{r}_{c}`` and the triangular factor ``a{k}_{r}_{c}`` stay for
    :func:`_replay`."""
    a = [[f"a{k}_{r}_{c}" for c in range(n)] for r in range(n)]
    v = [f"v{k}_{r}" for r in range(n)]
    out = [f"{indent}{a[r][c]} = {A[n * r + c]}" for r in range(n) for c in range(n)]
    out += [f"{indent}{v[r]} = {b[r]}" for r in range(n)]
    for c in range(n):
        for r in range(c + 1, n):
            flag = f"g{k}_{c}_{r}"
            out.append(f"{indent}{flag} = abs({a[r][c]}) > abs({a[c][c]})")
            swaps = [(a[c][j], a[r][j]) for j in range(c, n)] + [(v[c], v[r])]
            out.append(f"{indent}if {flag}:")
            out.append(f"{indent}    {', '.join(x for x, _ in swaps)} = {', '.join(y for _, y in swaps)}")
        for r in range(c + 1, n):
            out.append(f"{indent}l{k}_{r}_{c} = {a[r][c]} / {a[c][c]}")
            for j in range(c + 1, n):
                out.append(f"{indent}{a[r][j]} = {a[r][j]} - l{k}_{r}_{c} * {a[c][j]}")
            out.append(f"{indent}{v[r]} = {v[r]} - l{k}_{r}_{c} * {v[c]}")
    out += _back(k, n, v, [_p(s) for s in q], indent)
    return out


def _back(k: int, n: int, v: list[str], result: list[str], indent: str, negate: bool = False) -> list[str]:
    """Back substitution with the triangular factor of solve k: result = U⁻¹ v (−U⁻¹ v when ``negate``)."""
    out = []
    for r in reversed(range(n)):
        acc = v[r] + "".join(f" - a{k}_{r}_{j} * w{k}_{j}" for j in range(r + 1, n))
        out.append(f"{indent}w{k}_{r} = ({acc}) / a{k}_{r}_{r}")
    return out + [f"{indent}{result[r]} = {'-' if negate else ''}w{k}_{r}" for r in range(n)]


def _replay(k: int, n: int, rhs: list[str], result: list[str], tag: str, indent: str) -> list[str]:
    """Lines solving A d = rhs with solve k's recorded pivots and factors, result = −d (dq/dz = −A⁻¹ RZ)."""
    v = [f"u{tag}_{r}" for r in range(n)]
    out = [f"{indent}{v[r]} = {rhs[r]}" for r in range(n)]
    for c in range(n):
        for r in range(c + 1, n):
            out.append(f"{indent}if g{k}_{c}_{r}:")
            out.append(f"{indent}    {v[c]}, {v[r]} = {v[r]}, {v[c]}")
        for r in range(c + 1, n):
            out.append(f"{indent}{v[r]} = {v[r]} - l{k}_{r}_{c} * {v[c]}")
    return out + _back(k, n, v, result, indent, negate=True)


def program_source(program: Program, name: str, unpack: list[str], indent: str = "    ") -> str:
    """One function ``name(Y, P, i, row)`` computing ``program`` for sample i, returning its outputs as a tuple of
    floats (one tuple type for numba)."""
    groups: list[list[sp.Expr]] = []
    for step in program.steps:
        groups.append(list(step.A) + list(step.b) if isinstance(step, Solve) else list(step.RZ))
    groups.append(list(program.outputs))
    flat = [e for g in groups for e in g]
    subs, reduced = sp.cse(flat, symbols=sp.numbered_symbols("c"), optimizations="basic")
    level: dict[sp.Symbol, int] = {}
    solves = [s for s in program.steps if isinstance(s, Solve)]
    for j, step in enumerate(program.steps):
        made = step.q if isinstance(step, Solve) else [x for row in step.D for x in row]
        level.update({x: j + 1 for x in made})
    sub_level = []
    for sym, value in subs:
        lv = max((level.get(x, 0) for x in value.free_symbols), default=0)
        level[sym] = lv
        sub_level.append(lv)
    lines = [f"def {name}(Y, P, i, row):", *unpack]
    done = [False] * len(subs)

    def emit_subs(upto: int) -> None:
        for m, ((sym, value), lv) in enumerate(zip(subs, sub_level)):
            if not done[m] and lv <= upto:
                lines.append(f"{indent}{_p(sym)} = {_p(value)}")
                done[m] = True

    pos = 0
    for j, step in enumerate(program.steps):
        emit_subs(j)
        exprs = [_p(e) for e in reduced[pos:pos + len(groups[j])]]
        pos += len(groups[j])
        if isinstance(step, Solve):
            k = solves.index(step)
            lines += _gauss(k, step.n, exprs[:step.n ** 2], exprs[step.n ** 2:], step.q, indent)
        else:
            k = solves.index(step.solve)
            n, m = step.solve.n, len(step.D[0])
            for c in range(m):
                lines += _replay(k, n, [exprs[r * m + c] for r in range(n)], [_p(step.D[r][c]) for r in range(n)],
                                 f"{j}_{c}", indent)
    emit_subs(len(program.steps))
    outputs = [f"float({_p(e)})" for e in reduced[pos:]]
    lines.append(f"{indent}return ({', '.join(outputs)},)")
    return "\n".join(lines)


def kernel_source(eq: Equations) -> str:
    """A module of numba kernels for the model: ``stage_rhs`` and ``stage_sensitivity_rhs`` of the
    STAGE_RHS signature (the batch right-hand sides of the closed loop φ and of [φ; vec(Ṡ)], Ṡ = dφ/dx S
    + dφ/dp, S row-major), each sample at its own schedule row [t, s..., d...]."""
    n_x, n_p = len(eq.x), len(eq.p)
    width = n_x + n_x * n_p
    unpack = ["    t = row[0]"] + [f"    x{k} = Y[i, {k}]" for k in range(n_x)] \
        + [f"    p{k} = P[i, {k}]" for k in range(n_p)] \
        + [f"    {_p(s)} = row[{1 + k}]" for k, s in enumerate((*eq.s, *eq.d))]
    phi = program_source(eq.values(list(eq.phi)), "_phi", unpack)
    # the Jacobians without φ: the sensitivity kernel takes φ from _phi, so that x integrates to the same bits
    # with and without sensitivities (a vertex's value read from the corners is the evidence's at that point)
    jac = program_source(eq.jacobian(list(eq.phi), (*eq.x, *eq.p), values=False), "_jacobians", unpack)
    return f'''"""Numba kernels of a model of structure {eq.structure}: generated by sts-reach
(sts_core.modelling.codegen) from the model file; not to be edited."""
import math

from numba import carray, njit

N_X, N_P, ROW, WIDTH = {n_x}, {n_p}, {1 + len(eq.s) + len(eq.d)}, {width}


{phi}


{jac}


phi = njit(cache=True, inline="always")(_phi)
jacobians = njit(cache=True, inline="always")(_jacobians)


@njit(cache=True)
def rhs_block(n, Y, P, rows, out):
    for i in range(n):
        f = phi(Y, P, i, rows[i])
        for r in range(N_X):
            out[i, r] = f[r]


@njit(cache=True)
def sensitivity_block(n, Y, P, rows, out):
    for i in range(n):
        row = rows[i]
        f = phi(Y, P, i, row)
        v = jacobians(Y, P, i, row)
        for r in range(N_X):
            out[i, r] = f[r]
        for r in range(N_X):
            for c in range(N_P):
                acc = v[(N_X + N_P) * r + N_X + c]
                for k in range(N_X):
                    acc += v[(N_X + N_P) * r + k] * Y[i, N_X + N_P * k + c]
                out[i, N_X + N_P * r + c] = acc


def stage_rhs(n, y, p, sched, out):
    rhs_block(n, carray(y, (n, N_X)), carray(p, (n, N_P)), carray(sched, (n, ROW)), carray(out, (n, N_X)))


def stage_sensitivity_rhs(n, y, p, sched, out):
    sensitivity_block(n, carray(y, (n, WIDTH)), carray(p, (n, N_P)), carray(sched, (n, ROW)), carray(out, (n, WIDTH)))
'''
