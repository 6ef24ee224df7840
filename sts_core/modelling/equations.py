"""A model's equations traced with sympy, and everything the engine needs derived from them.

The model's functions are called once with symbols: ``control(t, x, p, m)`` gives u = K(t, x, p),
``dynamics(t, x, u, p, m)`` with u = K substituted gives the closed loop φ(t, x, p) = f(t, x, K, p)
(`eq:system generic`), ``output(t, x, u, p, m)`` gives y = ζ(t, x, K, p). From these, exactly (sympy):
∂φ/∂x and ∂φ/∂p (`eq:sensitivity system`), ∂ζ/∂x, ∂ζ/∂p (the total derivatives through u:
`eq:sensitivity y`) and ∂K/∂x, ∂K/∂p (`eq:sensitivity u reduced`). The identity of the model is a hash
of these equations and of its declarations.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Callable, Mapping

import sympy as sp

from .declarations import Declarations, ModelError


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


def math_namespace(signals: Mapping[str, Any]) -> SimpleNamespace:
    """``m``: what the model's functions compute with (sympy underneath, so that every derivative is exact)."""
    def signal(name: str):
        if name not in signals:
            raise ModelError(f"signals: unknown signal {name!r} (the signals: {', '.join(signals) or 'none'})")
        return signals[name]

    return SimpleNamespace(
        sin=sp.sin, cos=sp.cos, tan=sp.tan, asin=sp.asin, acos=sp.acos, atan=sp.atan, atan2=sp.atan2,
        sinh=sp.sinh, cosh=sp.cosh, tanh=sp.tanh, exp=sp.exp, log=sp.log, sqrt=sp.sqrt, abs=sp.Abs, sign=sp.sign,
        pi=sp.pi, e=sp.E, where=_where, min=sp.Min, max=sp.Max,
        clip=lambda a, lo, hi: sp.Min(sp.Max(a, lo), hi), signal=signal, Piecewise=sp.Piecewise)


@dataclass(frozen=True, eq=False)
class Equations:
    """The traced model: symbols t, x, p and s (the signals' components, flat), the matrices u = K, φ and ζ
    (columns), and their exact Jacobians; ``identity`` a hash of equations and declarations."""

    declarations: Declarations
    t: sp.Symbol
    x: tuple[sp.Symbol, ...]
    p: tuple[sp.Symbol, ...]
    s: tuple[sp.Symbol, ...]
    u: sp.Matrix
    phi: sp.Matrix
    zeta: sp.Matrix
    derived: dict[str, sp.Matrix] = field(default_factory=dict)

    def __post_init__(self) -> None:
        x, p = sp.Matrix(self.x), sp.Matrix(self.p)
        for name, m in (("phi", self.phi), ("zeta", self.zeta), ("u", self.u)):
            self.derived[f"{name}_x"] = _piecewise(m.jacobian(x))
            self.derived[f"{name}_p"] = _piecewise(m.jacobian(p))

    @property
    def identity(self) -> str:
        """sha256 (16 hex) of the equations (sympy's srepr) and of the declarations."""
        text = json.dumps({"equations": [sp.srepr(m) for m in (self.u, self.phi, self.zeta)],
                           "declarations": self.declarations.describe()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def arguments(self) -> tuple[sp.Symbol, ...]:
        """(t, x..., p..., s...): the arguments of every generated function."""
        return (self.t, *self.x, *self.p, *self.s)


def _piecewise(m: sp.Matrix) -> sp.Matrix:
    """Heaviside, Max and Min (from derivatives of Max, Min, Abs) as Piecewise, which every printer writes;
    DiracDelta (from the derivative of sign) as 0, its value wherever it is defined: the derivative almost
    everywhere, as that of a ``where`` is its branch's."""
    def printable(e: sp.Expr) -> sp.Expr:
        if e.has(sp.DiracDelta):
            e = e.replace(sp.DiracDelta, lambda *_: sp.S.Zero)
        return e.rewrite(sp.Piecewise) if e.has(sp.Heaviside, sp.Max, sp.Min) else e

    return m.applyfunc(printable)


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
        try:
            e = sp.sympify(values[name])
        except (sp.SympifyError, TypeError):
            raise ModelError(f"{where}: the value of {name!r} is not an expression ({values[name]!r})") from None
        stray = {str(s) for s in e.free_symbols} - {str(s) for s in allowed}
        if stray:
            raise ModelError(f"{where}: {name!r} uses {sorted(stray)[0]!r}, which is no state, parameter, input, "
                             "signal or t of the model")
        if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise ModelError(f"{where}: {name!r} is not finite ({e})")
        column.append(e)
    return sp.Matrix(column)


def trace(decl: Declarations) -> Equations:
    """The model's functions called with symbols (``control``, then ``dynamics`` and ``output`` with u = K),
    each mistake a ModelError naming the function and the key."""
    t = sp.Symbol("t", real=True)
    x = tuple(sp.Symbol(f"x{k}", real=True) for k in range(len(decl.states)))
    p = tuple(sp.Symbol(f"p{k}", real=True) for k in range(len(decl.parameters)))
    s, signals = [], {}
    for sig in decl.signals:
        comps = [sp.Symbol(f"s{len(s) + k}", real=True) for k in range(sig.width)]
        s += comps
        signals[sig.name] = comps[0] if sig.shape == () else sp.Matrix(comps).reshape(*sig.shape) \
            if len(sig.shape) == 2 else sp.Matrix(comps)
    allowed = {t, *x, *p, *s}
    m = math_namespace(signals)
    X = dict(zip(decl.states.names, x))
    P = dict(zip(decl.parameters.names, p))
    u = _matrix(_call(decl.control, "control", t, _Variables("state", X, "control"), _Variables("parameter", P, "control"),
                      m), decl.inputs.names, "control", "input", allowed)
    U = dict(zip(decl.inputs.names, u))
    phi = _matrix(_call(decl.dynamics, "dynamics", t, _Variables("state", X, "dynamics"),
                        _Variables("input", U, "dynamics"), _Variables("parameter", P, "dynamics"), m),
                  decl.states.names, "dynamics", "state", allowed)
    zeta = _matrix(_call(decl.output, "output", t, _Variables("state", X, "output"), _Variables("input", U, "output"),
                         _Variables("parameter", P, "output"), m), decl.outputs.names, "output", "output", allowed)
    return Equations(decl, t, x, p, tuple(s), u, phi, zeta)
