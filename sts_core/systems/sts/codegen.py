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


def _entries(name: str, outputs: dict[str, sp.Matrix], terms: dict | None) -> list[tuple[str, tuple, sp.Expr]]:
    """(output, index, expression) of every entry of kernel ``name``, row-major, zeros included (``terms``: the
    sin/cos map of :func:`_trig_symbols`, for the scalar kernels)."""
    entries = []
    for out_name, mat in outputs.items():
        arr = np.array(mat.tolist(), dtype=object)
        if arr.shape[1] == 1:
            arr = arr[:, 0]
        for idx in np.ndindex(arr.shape):
            expr = arr[idx].xreplace(terms) if terms is not None else sp.sympify(arr[idx])
            if terms is not None and expr.has(sp.sin, sp.cos):
                raise ValueError(f"{name}: {out_name}{list(idx)} keeps a trigonometric term not in TRIG")
            entries.append((out_name, idx, expr))
    return entries


def _scalar_function(name: str, groups: dict[str, list[sp.Symbol]], outputs: dict[str, sp.Matrix], doc: str,
                     terms: dict) -> str:
    """A scalar kernel for numba: one tuple argument per group of symbols, the outputs' entries returned as
    one flat tuple of floats (row-major, output after output). Tuples in and out, so that numba inlines it
    into the batch loop (``inline="always"``; a call of more than ~30 arguments compiles to ``*args``,
    which its inliner refuses) and the entries stay in registers instead of scratch arrays."""
    printer = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    slots = [(f"{o}_{'_'.join(map(str, idx))}", e) for o, idx, e in _entries(name, outputs, terms)]
    nonzero = [(slot, e) for slot, e in slots if e != 0]
    repl, reduced = sp.cse([e for _, e in nonzero], symbols=sp.numbered_symbols("t"), optimizations="basic")
    lines = [f"def {name}({', '.join(groups)}):", f'    """{doc}"""']
    lines += [f"    {', '.join(map(str, syms))}{',' if len(syms) == 1 else ''} = {group}" for group, syms in groups.items()]
    lines += [f"    {sym} = {printer.doprint(expr)}" for sym, expr in repl]
    lines += [f"    {slot} = {float(e)!r}" if e.is_Number else f"    {slot} = {printer.doprint(e)}"
              for (slot, _), e in zip(nonzero, reduced)]
    lines.append(f"    return ({', '.join(slot if e != 0 else '0.0' for slot, e in slots)})")
    return "\n".join(lines) + "\n"


def _function(name: str, args: list[sp.Symbol], outputs: dict[str, sp.Matrix], doc: str) -> str:
    """A NumPy function of batched columns that fills outputs of shape (..., *entry shape)."""
    printer = NumPyPrinter({"fully_qualified_modules": True})
    nonzero = [(o, idx, e) for o, idx, e in _entries(name, outputs, None) if e != 0]
    repl, reduced = sp.cse([e for *_, e in nonzero], symbols=sp.numbered_symbols("t"), optimizations="basic")
    lines = [f"def {name}({', '.join(str(a) for a in args)}, {', '.join(outputs)}):", f'    """{doc}"""']
    lines += [f"    {sym} = {printer.doprint(expr)}" for sym, expr in repl]
    lines += [f"    {o}[{', '.join(['...', *map(str, idx)])}] = {printer.doprint(e)}"
              for (o, idx, _), e in zip(nonzero, reduced)]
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
    groups = {"trig": trig, "dtheta": list(s.dtheta), "p": list(s.p), "u": list(s.u)}
    forms = closed_forms()
    dynamics = forms["dynamics"][1]  # the numba kernels print the same expressions as the NumPy closed forms
    shapes = {name: _shapes(outputs) for name, (_, outputs, _) in forms.items()}
    parts = [
        '"""Generated by ``python -m sts_core.systems.sts.codegen`` from sts_core/systems/sts/model.py. Do not edit."""\n\n'
        f"import numpy\n\nSHAPES = {shapes!r}\n",
        _scalar_function("mass_and_forcing", groups, {k: dynamics[k] for k in ("M", "A", "b")},
                         "M (3,3), A_τ (3,4) and b = A_τu − F of eq:EulerLagrange, flat.", terms),
        _scalar_function("residual_jacobians", {**groups, "ddtheta": list(s.ddtheta)},
                         {"drdx": dynamics["dr_dx"], "drdp": dynamics["dr_dp"]},
                         "∂r/∂x (3,6) and ∂r/∂p (3,12) of r = A_τu − F − M θ̈ at θ̈ = ddtheta, flat.", terms),
        *(_function(f"closed_form_{name}", args, outputs, f"{doc} NumPy, on batched columns; fills the outputs.")
          for name, (args, outputs, doc) in forms.items()),
    ]
    return "\n\n".join(parts)


if __name__ == "__main__":
    TARGET.write_text(generate())
    print(f"wrote {TARGET}")
