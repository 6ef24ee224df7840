"""Generate ``sts_core/systems/sts/_generated.py``: scalar kernels of the model's closed forms for numba.

The source of truth stays :mod:`sts_core.systems.sts.model`; this module prints its expressions (after common-
subexpression elimination) as straight-line scalar Python that numba compiles. The kernels take the
sines and cosines of θ1, θ2, θ3 and of their sums (:data:`TRIG`) as arguments: the caller computes them
once per sample from six library calls (:func:`sts_core.systems.sts.kernels.trig`), where the model as
printed would make 24 in a sensitivity right-hand side, and the trigonometric calls were most of its cost. The generated file
is committed so that numba can cache its compiled code; a test checks that it is up to date.
Regenerate with ``python -m sts_core.systems.sts.codegen``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

from . import model

TARGET = Path(__file__).with_name("_generated.py")
TRIG = ("s1", "c1", "s2", "c2", "s3", "c3", "s12", "c12", "s23", "c23", "s123", "c123")


def _trig_symbols(theta) -> tuple[list[sp.Symbol], dict]:
    """The symbols of :data:`TRIG` and the map from the model's sin/cos terms to them."""
    syms = sp.symbols(" ".join(TRIG), real=True)
    c, s = model._trig(theta)
    terms = {}
    for k, key in enumerate(("1", "2", "3", "12", "23", "123")):
        terms[s[key]], terms[c[key]] = syms[2 * k], syms[2 * k + 1]
    return list(syms), terms


def _function(name: str, args: list[sp.Symbol], outputs: dict[str, sp.Matrix], doc: str, terms: dict | None = None
              ) -> str:
    """A scalar kernel for numba (``terms``: the sin/cos map of :func:`_trig_symbols`), or, without
    ``terms``, a NumPy function of batched columns that fills outputs of shape (..., *entry shape)."""
    scalar = terms is not None
    printer = (PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"}) if scalar
               else NumPyPrinter({"fully_qualified_modules": True}))
    flat, slots = [], []
    for out_name, mat in outputs.items():
        arr = np.array(mat.tolist(), dtype=object)
        if arr.shape[1] == 1:
            arr = arr[:, 0]
        for idx in np.ndindex(arr.shape):
            if arr[idx] != 0:
                expr = arr[idx].xreplace(terms) if scalar else sp.sympify(arr[idx])
                if scalar and expr.has(sp.sin, sp.cos):
                    raise ValueError(f"{name}: {out_name}{list(idx)} keeps a trigonometric term not in TRIG")
                flat.append(expr)
                slots.append((out_name, idx))
    repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("t"), optimizations="basic")
    arg_names = ", ".join(str(a) for a in args)
    lines = [f"def {name}({arg_names}, {', '.join(outputs)}):", f'    """{doc}"""']
    lines += [f"    {sym} = {printer.doprint(expr)}" for sym, expr in repl]
    for (out_name, idx), expr in zip(slots, reduced):
        where = ", ".join(map(str, idx)) if scalar else ", ".join(["...", *map(str, idx)])
        lines.append(f"    {out_name}[{where}] = {printer.doprint(expr)}")
    return "\n".join(lines) + "\n"


def _shapes(outputs: dict[str, sp.Matrix]) -> dict[str, tuple[int, ...]]:
    return {name: tuple(m.shape) if m.shape[1] != 1 else (m.shape[0],) for name, m in outputs.items()}


def closed_forms() -> dict[str, tuple[list[sp.Symbol], dict[str, sp.Matrix], str]]:
    """name → (arguments, outputs, docstring) of the NumPy closed forms (:mod:`.closed_forms`)."""
    s = model.symbols()
    M = model.mass_matrix(s.theta, s.p)
    A = model.input_matrix(s.theta, s.p)
    b = A * sp.Matrix(s.u) - model.force_vector(s.theta, s.dtheta, s.p)
    r = b - M * sp.Matrix(s.ddtheta)
    x = sp.Matrix(s.theta + s.dtheta)
    zeta = model.com_map(s.theta, s.dtheta, s.p)
    state = [*s.theta, *s.dtheta, *s.p]
    return {
        "dynamics_values": ([*state, *s.u], {"M": M, "A": A, "b": b}, "M, A_τ and b = A_τu − F (eq:EulerLagrange)."),
        "dynamics": ([*state, *s.u, *s.ddtheta],
                     {"M": M, "b": b, "A": A, "dr_dx": r.jacobian(x), "dr_dp": r.jacobian(sp.Matrix(s.p))},
                     "M, b, A_τ and the Jacobians of r = A_τu − F − M θ̈ in x and p at θ̈ = ddtheta."),
        "com_values": (state, {"zeta": zeta}, "ζ (eq:zeta)."),
        "com_map": (state, {"zeta": zeta, "dzeta_dx": zeta.jacobian(x), "dzeta_dp": zeta.jacobian(sp.Matrix(s.p))},
                    "ζ (eq:zeta) and its Jacobians ∂ζ/∂x (eq:dzetadx) and ∂ζ/∂p (eq:dzetadp)."),
    }


def generate() -> str:
    s = model.symbols()
    trig, terms = _trig_symbols(s.theta)
    base = [*trig, *s.dtheta, *s.p, *s.u]
    forms = closed_forms()
    dynamics = forms["dynamics"][1]  # the numba kernels print the same expressions as the NumPy closed forms
    shapes = {name: _shapes(outputs) for name, (_, outputs, _) in forms.items()}
    parts = [
        '"""Generated by ``python -m sts_core.systems.sts.codegen`` from sts_core/systems/sts/model.py. Do not edit."""\n\n'
        f"import numpy\n\nSHAPES = {shapes!r}\n",
        _function("mass_and_forcing", base, {k: dynamics[k] for k in ("M", "A", "b")},
                  "M, A_τ and b = A_τu − F of eq:EulerLagrange, written into M (3,3), A (3,4), b (3,).", terms),
        _function("residual_jacobians", base + list(s.ddtheta),
                  {"drdx": dynamics["dr_dx"], "drdp": dynamics["dr_dp"]},
                  "∂r/∂x (3,6) and ∂r/∂p (3,12) of r = A_τu − F − M θ̈ at θ̈ = ddtheta.", terms),
        *(_function(f"closed_form_{name}", args, outputs, f"{doc} NumPy, on batched columns; fills the outputs.")
          for name, (args, outputs, doc) in forms.items()),
    ]
    return "\n\n".join(parts)


if __name__ == "__main__":
    TARGET.write_text(generate())
    print(f"wrote {TARGET}")
