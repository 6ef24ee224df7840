"""A model's equations traced with sympy, and everything the engine needs derived from them.

The model's functions are called once with symbols: ``control(t, x, p, m[, d])`` gives u = K(t, x, p, d),
``dynamics(t, x, u, p, m)`` with u = K substituted gives the closed loop φ(t, x, p) = f(t, x, K, p)
(`eq:system generic`), ``output(t, x, u, p, m)`` gives y = ζ(t, x, K, p), and ``x0(p, m)``, when the initial
state is a function of the parameters, x(t0) = x0(p). A linear solve ``m.solve(A, b)`` inside them (a mass
matrix) stays a step of its own (:class:`~sts_core.modelling.program.Solve`): the kernels solve it per sample
and its derivatives come by implicit differentiation. From these, exactly: dφ/dx and dφ/dp (`eq:sensitivity
system`), dζ/dx, dζ/dp (through u: `eq:sensitivity y`), dK/dx, dK/dp (`eq:sensitivity u reduced`) and S(t0) =
dx0/dp, as programs (:meth:`Equations.values`, :meth:`Equations.jacobian`). The model's identity is a hash of
these equations and of its declarations; its ``structure``, which keys the generated kernels, leaves out every
number that travels as data (the box, the signals' and the design variables' values).
"""

from __future__ import annotations

import hashlib
import inspect
import json
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Callable, Mapping, Sequence

import sympy as sp

from .declarations import Declarations, ModelError
from .program import Program, Solve, jacobian_program, value_program


class _Variables:
    """Attribute (and item) access by name to the symbols of one kind, for the model's functions."""

    def __init__(self, kind: str, values: Mapping[str, Any], where: str):
        self.__dict__["_kind"], self.__dict__["_values"], self.__dict__["_where"] = kind, dict(values), where

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return self._values[name]
        except KeyError:
            raise ModelError(f"{self._where}: unknown {self._kind} {name!r} in an expression (the {self._kind}s: "
                             f"{', '.join(self._values) or 'none'})") from None

    __getitem__ = __getattr__

    def __setattr__(self, name, value):
        raise ModelError(f"{self._where}: assigns to {self._kind} {name!r} (return the values in a dict instead)")


def _where(condition, a, b):
    return sp.Piecewise((sp.sympify(a), condition), (sp.sympify(b), True))


def math_namespace(signals: Mapping[str, Any], solve: Callable | None = None, where: str = "") -> SimpleNamespace:
    """``m``: what the model's functions compute with (sympy underneath, so that every derivative is exact);
    ``solve`` records a linear solve (``m.solve(A, b)``) where the function may make one."""
    def signal(name: str):
        if name not in signals:
            raise ModelError(f"signals: unknown signal {name!r} (the signals: {', '.join(signals) or 'none'})")
        return signals[name]

    def no_solve(A, b):
        raise ModelError(f"{where}: m.solve is for dynamics, control and output (a linear solve of the motion)")

    return SimpleNamespace(
        sin=sp.sin, cos=sp.cos, tan=sp.tan, asin=sp.asin, acos=sp.acos, atan=sp.atan, atan2=sp.atan2,
        sinh=sp.sinh, cosh=sp.cosh, tanh=sp.tanh, exp=sp.exp, log=sp.log, sqrt=sp.sqrt, abs=sp.Abs, sign=sp.sign,
        pi=sp.pi, e=sp.E, where=_where, min=sp.Min, max=sp.Max,
        clip=lambda a, lo, hi: sp.Min(sp.Max(a, lo), hi), signal=signal, Piecewise=sp.Piecewise,
        solve=solve or no_solve)


@dataclass(frozen=True, eq=False)
class Equations:
    """The traced model: symbols t, x, p, s (the signals' components, flat) and d (the design variables that the
    equations read), the columns u = K, φ, ζ and x0, and the model's linear solves in order; ``identity`` a hash
    of equations and declarations, ``structure`` of what the kernels' code depends on."""

    declarations: Declarations
    t: sp.Symbol
    x: tuple[sp.Symbol, ...]
    p: tuple[sp.Symbol, ...]
    s: tuple[sp.Symbol, ...]
    d: tuple[sp.Symbol, ...]
    u: sp.Matrix
    phi: sp.Matrix
    zeta: sp.Matrix
    x0: sp.Matrix
    solves: tuple[Solve, ...] = ()
    reference: Mapping[str, sp.Expr] = field(default_factory=dict)  # name -> expression of t and s (drawn only)

    @property
    def arguments(self) -> tuple[sp.Symbol, ...]:
        """(t, x..., p..., s..., d...): the arguments of every generated function."""
        return (self.t, *self.x, *self.p, *self.s, *self.d)

    def values(self, exprs: Sequence[sp.Expr]) -> Program:
        """The program computing ``exprs`` (with the solves they need)."""
        return value_program(self.arguments, self.solves, exprs)

    def jacobian(self, exprs: Sequence[sp.Expr], wrt: Sequence[sp.Symbol], values: bool = True) -> Program:
        """The program computing (``exprs`` and) their total Jacobian with respect to ``wrt``, row-major."""
        return jacobian_program(self.arguments, self.solves, exprs, wrt, values)

    def _equations(self, x0: bool = True) -> list[str]:
        """The equations as text; x0 when it is a function of the parameters (numbers are declarations), and
        the reference when the model gives one (both with ``x0``: the kernels' code reads neither)."""
        initial = [sp.srepr(self.x0)] if x0 and self.declarations.x0_function is not None else []
        reference = [sp.srepr(sorted(self.reference.items()))] if x0 and self.reference else []
        return ([sp.srepr(m) for m in (self.u, self.phi, self.zeta)] + initial
                + [sp.srepr((s.q, s.A, s.b)) for s in self.solves] + reference)

    @property
    def identity(self) -> str:
        """sha256 (16 hex) of the equations (sympy's srepr) and of the declarations."""
        text = json.dumps({"equations": self._equations(), "declarations": self.declarations.describe()},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def structure(self) -> str:
        """sha256 (16 hex) of what the generated kernels' code depends on: the equations and the numbers of
        states, parameters, signal components and design symbols (not the values a run takes)."""
        text = json.dumps({"equations": self._equations(x0=False), "sizes": [len(self.x), len(self.p), len(self.s),
                                                                             len(self.d)]}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _call(fn: Callable, where: str, *args) -> Mapping:
    try:
        out = fn(*args)
    except ModelError:
        raise
    except TypeError as exc:
        if "truth value" in str(exc) or "Relational" in str(exc):
            raise ModelError(f"{where}: branches on an expression (`if`, `and`, `or` or a comparison of x, p or t); "
                             f"write m.where(condition, a, b) instead") from None
        raise ModelError(f"{where}: raised TypeError: {exc}") from None
    except Exception as exc:  # the model's own mistake, whatever it is: one line naming the function
        raise ModelError(f"{where}: raised {type(exc).__name__}: {exc}") from None
    if not isinstance(out, Mapping):
        raise ModelError(f"{where}: must return a dict name -> expression, got {type(out).__name__}")
    return out


def _matrix(values: Mapping, names: tuple[str, ...], where: str, what: str, allowed: set) -> sp.Matrix:
    for name in values:
        if name not in names:
            raise ModelError(f"{where}: {name!r} is not a{'n' if what[0] in 'aeiou' else ''} {what} of the model "
                             f"(its {what}s: {', '.join(names)})")
    column = []
    for name in names:
        if name not in values:
            raise ModelError(f"{where}: no {'derivative' if what == 'state' else 'value'} for {what} {name!r}")
        column.append(_expression(values[name], f"{where}: {name!r}", allowed))
    return sp.Matrix(column)


def _expression(value: Any, where: str, allowed: set) -> sp.Expr:
    try:
        e = sp.sympify(value)
    except (sp.SympifyError, TypeError):
        raise ModelError(f"{where} is not an expression ({value!r})") from None
    stray = {str(s) for s in e.free_symbols} - {str(s) for s in allowed}
    if stray:
        raise ModelError(f"{where} uses {sorted(stray)[0]!r}, which is no state, parameter, input, signal, design "
                         "variable or t of the model")
    if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ModelError(f"{where} is not finite ({e})")
    return e


class _Solves:
    """``m.solve(A, b)`` of one trace: A a list of rows, b a list; the result a list of new symbols, the solve
    recorded."""

    def __init__(self, allowed: set, where: Callable[[], str]):
        self.solves: list[Solve] = []
        self.allowed, self.where = allowed, where

    def __call__(self, A, b):
        here = f"{self.where()}: m.solve"
        rows = A.tolist() if isinstance(A, sp.MatrixBase) else A
        b = list(b) if not isinstance(b, sp.MatrixBase) else list(b)
        if not isinstance(rows, (list, tuple)) or not rows or not all(isinstance(r, (list, tuple)) for r in rows):
            raise ModelError(f"{here}: A must be a list of rows (lists), got {A!r}")
        n = len(rows)
        if any(len(r) != n for r in rows) or len(b) != n:
            raise ModelError(f"{here}: A must be square and b as long as A ({n} rows; got rows of "
                             f"{sorted({len(r) for r in rows})} and b of {len(b)})")
        k = len(self.solves)
        A_m = sp.Matrix([[_expression(v, f"{here}: A[{i}][{j}]", self.allowed) for j, v in enumerate(r)]
                         for i, r in enumerate(rows)])
        b_m = sp.Matrix([_expression(v, f"{here}: b[{i}]", self.allowed) for i, v in enumerate(b)])
        q = tuple(sp.Symbol(f"q{k}_{i}", real=True) for i in range(n))
        self.solves.append(Solve(q, A_m, b_m))
        self.allowed |= set(q)
        return list(q)


def _takes_design(fn: Callable) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 5 or any(p.kind == p.VAR_POSITIONAL for p in params)


def symbols(decl: Declarations) -> tuple[sp.Symbol, tuple, tuple, tuple, dict, tuple, dict]:
    """(t, x, p, s, signals name → symbol or matrix, d, design name → symbol) of a model's declarations."""
    t = sp.Symbol("t", real=True)
    x = tuple(sp.Symbol(f"x{k}", real=True) for k in range(len(decl.states)))
    p = tuple(sp.Symbol(f"p{k}", real=True) for k in range(len(decl.parameters)))
    s, signals = [], {}
    for sig in decl.all_signals:
        comps = [sp.Symbol(f"s{len(s) + k}", real=True) for k in range(sig.width)]
        s += comps
        signals[sig.name] = comps[0] if sig.shape == () else sp.Matrix(comps).reshape(*sig.shape) \
            if len(sig.shape) == 2 else sp.Matrix(comps)
    constants = [v for v in decl.design if v.kind == "constant"]
    d = tuple(sp.Symbol(f"d{k}", real=True) for k in range(len(constants)))
    return t, x, p, tuple(s), signals, d, {v.name: sym for v, sym in zip(constants, d)}


def initial_state(decl: Declarations, p: tuple[sp.Symbol, ...]) -> sp.Matrix:
    """x0 as a column of expressions of the parameters (numbers when the model gives numbers)."""
    if decl.x0_function is None:
        return sp.Matrix([sp.Float(v) if v != int(v) else sp.Integer(int(v)) for v in decl.x0])
    P = dict(zip(decl.parameters.names, p))
    values = _call(decl.x0_function, "x0", _Variables("parameter", P, "x0"), math_namespace({}, where="x0"))
    return _matrix(values, decl.states.names, "x0", "state", set(p))


def reference_motion(decl: Declarations, t: sp.Symbol, s: tuple[sp.Symbol, ...],
                     signals: Mapping[str, Any]) -> dict[str, sp.Expr]:
    """``reference_motion(t, m)``: the motion the controller tracks, name → expression of t (and the signals), for
    any of the model's states, outputs and inputs; drawn beside the nominal, never integrated."""
    if decl.reference is None:
        return {}
    values = _call(decl.reference, "reference_motion", t, math_namespace(signals, where="reference_motion"))
    names = (*decl.states.names, *decl.outputs.names, *decl.inputs.names)
    out = {}
    for name, value in values.items():
        if name not in names:
            raise ModelError(f"reference_motion: {name!r} is not a state, output or input of the model (its states, "
                             f"outputs and inputs: {', '.join(names)})")
        out[name] = _expression(value, f"reference_motion: {name!r}", {t, *s})
    return out


def trace(decl: Declarations) -> Equations:
    """The model's functions called with symbols (``control``, then ``dynamics`` and ``output`` with u = K,
    and x0), each mistake a ModelError naming the function and the key."""
    if decl.control is None:
        raise ModelError("control: the model's LQR is not designed yet (sts_core.modelling.lqr.design)")
    t, x, p, s, signals, d, D = symbols(decl)
    allowed = {t, *x, *p, *s, *d}
    where = ["control"]
    solves = _Solves(allowed, lambda: where[0])
    m = math_namespace(signals, solves)
    X = dict(zip(decl.states.names, x))
    P = dict(zip(decl.parameters.names, p))
    args = [t, _Variables("state", X, "control"), _Variables("parameter", P, "control"), m]
    if _takes_design(decl.control):
        args.append(_Variables("design variable", D, "control"))
    u = _matrix(_call(decl.control, "control", *args), decl.inputs.names, "control", "input", solves.allowed)
    U = dict(zip(decl.inputs.names, u))
    where[0] = "dynamics"
    phi = _matrix(_call(decl.dynamics, "dynamics", t, _Variables("state", X, "dynamics"),
                        _Variables("input", U, "dynamics"), _Variables("parameter", P, "dynamics"), m),
                  decl.states.names, "dynamics", "state", solves.allowed)
    where[0] = "output"
    zeta = _matrix(_call(decl.output, "output", t, _Variables("state", X, "output"), _Variables("input", U, "output"),
                         _Variables("parameter", P, "output"), m), decl.outputs.names, "output", "output",
                   solves.allowed)
    return Equations(decl, t, x, p, s, d, u, phi, zeta, initial_state(decl, p), tuple(solves.solves),
                     reference_motion(decl, t, s, signals))


@dataclass(frozen=True, eq=False)
class OpenLoop:
    """f(t, x, u, p) of a model with u free (for the LQR's linearisation) and û(t) of its ``nominal_input``:
    symbols as :class:`Equations`' and ``u`` (n_u,), the column ``f``, ``u_hat`` and the solves of f."""

    equations: Equations  # the symbols; u, phi, zeta unused
    u: tuple[sp.Symbol, ...]
    f: sp.Matrix
    u_hat: sp.Matrix
    solves: tuple[Solve, ...]

    @property
    def arguments(self) -> tuple[sp.Symbol, ...]:
        return (*self.equations.arguments, *self.u)

    @property
    def identity(self) -> str:
        """sha256 (16 hex) of f, û and the solves (sympy's srepr) and of the declarations: the identity of a model
        whose controller is the LQR designed from them."""
        text = json.dumps({"open loop": [sp.srepr(m) for m in (self.f, self.u_hat)]
                           + [sp.srepr((s.q, s.A, s.b)) for s in self.solves]
                           + ([sp.srepr(self.equations.x0)] if self.equations.declarations.x0_function else []),
                           "declarations": self.equations.declarations.describe()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def trace_open_loop(decl: Declarations) -> OpenLoop:
    """``dynamics`` with the inputs as symbols, and ``nominal_input(t, m)``: what the LQR needs."""
    t, x, p, s, signals, d, _ = symbols(decl)
    u = tuple(sp.Symbol(f"u{k}", real=True) for k in range(len(decl.inputs)))
    allowed = {t, *x, *p, *s, *d, *u}
    solves = _Solves(allowed, lambda: "dynamics")
    m = math_namespace(signals, solves)
    X, P, U = (dict(zip(c.names, v)) for c, v in ((decl.states, x), (decl.parameters, p), (decl.inputs, u)))
    f = _matrix(_call(decl.dynamics, "dynamics", t, _Variables("state", X, "dynamics"),
                      _Variables("input", U, "dynamics"), _Variables("parameter", P, "dynamics"), m),
                decl.states.names, "dynamics", "state", solves.allowed)
    u_hat = _matrix(_call(decl.nominal_input, "nominal_input", t, math_namespace(signals, where="nominal_input")),
                    decl.inputs.names, "nominal_input", "input", {t, *s, *d})
    eq = Equations(decl, t, x, p, s, d, sp.Matrix(u), f, sp.Matrix([]), initial_state(decl, p))
    return OpenLoop(eq, u, f, u_hat, tuple(solves.solves))
