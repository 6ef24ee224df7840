"""Model files traced with sympy (sts_core.modelling): the declarations' checks, the derived equations
against a hand derivation, the compiled kernels against the NumPy path, and a model with a Piecewise
control and a tabulated signal against its closed-form solution."""

import importlib.util
import textwrap

import numpy as np
import pytest
import sympy as sp

from sts_core import integrate
from sts_core import modelling as M

MSD = textwrap.dedent('''
    states = {"x": "m", "v": "m/s"}
    parameters = {"m": (1.0, 0.9, 1.1, "kg"), "c": (0.5, 0.4, 0.6, "N s/m")}
    inputs = {"F": "N"}
    outputs = {"force": "N"}
    x0 = {"x": 0.0, "v": 0.0}
    time = (0.0, 3.0, 0.01)

    def control(t, x, p, m):
        return {"F": -10 * (x.x - 0.1 * m.sin(t)) - 4 * x.v}

    def dynamics(t, x, u, p, m):
        return {"x": x.v, "v": (u.F - p.c * x.v) / p.m}

    def output(t, x, u, p, m):
        return {"force": p.m * x.v}
''')

# ẋ = u + a r(t), u = 2b for t < 1 and 0 after, r the ramp 0 → 1 on [0, 1] then 1: in closed form
# x = 2bt + a t²/2 before t = 1, 2b + a/2 + a (t − 1) after; y = x + a.
SWITCH = textwrap.dedent('''
    states = {"x": "1"}
    parameters = {"a": (1.0, 0.5, 1.5), "b": (1.0, 0.8, 1.2)}
    inputs = {"u": "1"}
    outputs = {"y": "1"}
    x0 = {"x": 0.0}
    time = (0.0, 2.0, 0.01)
    signals = {"r": ([0.0, 1.0, 2.0], [0.0, 1.0, 1.0])}

    def control(t, x, p, m):
        return {"u": m.where(t < 1.0, 2.0 * p.b, 0.0)}

    def dynamics(t, x, u, p, m):
        return {"x": u.u + p.a * m.signal("r")}

    def output(t, x, u, p, m):
        return {"y": x.x + p.a}
''')


def _namespace(source: str) -> dict:
    ns: dict = {}
    exec(compile(source, "model.py", "exec"), ns)
    return ns


def _kernels(eq, tmp_path):
    path = tmp_path / f"k_{eq.identity}.py"
    path.write_text(M.kernel_source(eq))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_traced_equations_and_their_jacobians_are_the_hand_derived_ones():
    """φ = [v, (F − c v)/m] with F = −10 (x − 0.1 sin t) − 4 v, and its Jacobians, at random points."""
    eq = M.trace(M.declarations(_namespace(MSD), "msd"))
    system = M.SymbolicSystem(eq)
    rng = np.random.default_rng(3)
    x, p, t = rng.normal(size=(5, 2)), rng.uniform([0.9, 0.4], [1.1, 0.6], (5, 2)), 0.7
    F = -10 * (x[:, 0] - 0.1 * np.sin(t)) - 4 * x[:, 1]
    f, jx, jp = system.rhs_and_jacobians((np.float64(t),), x, p)
    m, c = p[:, 0], p[:, 1]
    np.testing.assert_allclose(f, np.stack([x[:, 1], (F - c * x[:, 1]) / m], axis=1), rtol=1e-14)
    np.testing.assert_allclose(jx[:, 1], np.stack([-10 / m, (-4 - c) / m], axis=1), rtol=1e-14)
    np.testing.assert_allclose(jp[:, 1], np.stack([-(F - c * x[:, 1]) / m**2, -x[:, 1] / m], axis=1), rtol=1e-14)
    assert np.all(jx[:, 0] == [0.0, 1.0]) and np.all(jp[:, 0] == 0.0)
    assert eq.identity == M.trace(M.declarations(_namespace(MSD), "msd")).identity  # deterministic
    assert eq.identity != M.trace(M.declarations(_namespace(MSD.replace("-10 *", "-12 *")), "msd")).identity


def test_a_piecewise_control_and_a_tabulated_signal_give_the_closed_form(tmp_path):
    """The switch model through both paths (NumPy and the compiled kernels): x, S^x and S^y equal the closed
    form to the integration tolerance."""
    eq = M.trace(M.declarations(_namespace(SWITCH), "switch"))
    P = np.array([[1.0, 1.0], [0.5, 1.2], [1.5, 0.8]])
    t = eq.declarations.t_eval
    a, b = P[:, :1], P[:, 1:]
    before = t[None] < 1.0
    x = np.where(before, 2 * b * t + a * t**2 / 2, 2 * b + a / 2 + a * (t - 1))
    S = np.stack([np.where(before, t**2 / 2, 0.5 + (t - 1)) + 0 * a, np.where(before, 2 * t, 2.0) + 0 * b], axis=-1)
    for kernels in (None, _kernels(eq, tmp_path)):
        d = M.model_description(eq, kernels)
        sol = integrate(d.system, P, t, sensitivities=True, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sol.x[..., 0], x, atol=1e-8)
        np.testing.assert_allclose(sol.S_x[..., 0, :], S, atol=1e-8)
        Sy = d.output_sensitivity(sol.x, sol.S_x, P)
        np.testing.assert_allclose(Sy[..., 0, :], S + np.array([1.0, 0.0]), atol=1e-8)
        np.testing.assert_allclose(d.output_map(sol.x, P)[..., 0], x + a, atol=1e-8)
        np.testing.assert_allclose(d.input_map(sol.x, P)[..., 0], np.where(before, 2 * b, 0.0) + 0 * a)


def test_compiled_kernels_integrate_what_the_numpy_path_integrates(tmp_path):
    """The generated numba kernels (the compiled integrator) and sympy's lambdify (the NumPy path): the same
    x and S^x to round-off, on 40 samples of the box."""
    eq = M.trace(M.declarations(_namespace(MSD), "msd"))
    numpy_path = M.SymbolicSystem(eq)
    compiled = M.SymbolicSystem(eq, _kernels(eq, tmp_path))
    P = np.random.default_rng(1).uniform([0.9, 0.4], [1.1, 0.6], (40, 2))
    t = eq.declarations.t_eval
    a = integrate(numpy_path, P, t, sensitivities=True)
    b = integrate(compiled, P, t, sensitivities=True)
    assert a.n_steps == b.n_steps
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(b.S_x, a.S_x, rtol=0, atol=1e-13)


def test_a_sign_in_the_dynamics_is_differentiated_almost_everywhere(tmp_path):
    """A push of 0.2 N against the side of x = 0.5, −0.2 sign(x − 0.5): the Jacobians carry its derivative
    where it has one (0, not sympy's DiracDelta, which no printer writes), and the compiled kernels integrate
    what the NumPy path does (x stays below 0.5: no chattering across the jump)."""
    source = MSD.replace("(u.F - p.c * x.v) / p.m}", "(u.F - p.c * x.v - 0.2 * m.sign(x.x - 0.5)) / p.m}")
    eq = M.trace(M.declarations(_namespace(source), "msd"))
    assert not any(e.has(sp.DiracDelta) for m in eq.derived.values() for e in m)
    system = M.SymbolicSystem(eq)
    rng = np.random.default_rng(5)
    x, p, t = rng.normal(size=(6, 2)), rng.uniform([0.9, 0.4], [1.1, 0.6], (6, 2)), 0.3
    _, jx, _ = system.rhs_and_jacobians((np.float64(t),), x, p)
    np.testing.assert_allclose(jx[:, 1], np.stack([-10 / p[:, 0], (-4 - p[:, 1]) / p[:, 0]], axis=1), rtol=1e-14)
    P = rng.uniform([0.9, 0.4], [1.1, 0.6], (8, 2))
    a = integrate(system, P, eq.declarations.t_eval, sensitivities=True)
    b = integrate(M.SymbolicSystem(eq, _kernels(eq, tmp_path)), P, eq.declarations.t_eval, sensitivities=True)
    assert np.all(a.status == 0) and a.n_steps == b.n_steps
    np.testing.assert_allclose(b.S_x, a.S_x, rtol=0, atol=1e-13)


@pytest.mark.parametrize("edit, message", [
    (("    return {\"x\": x.v, \"v\": (u.F - p.c * x.v) / p.m}", "    return {\"x\": x.v}"),
     "^dynamics: no derivative for state 'v'$"),
    (("p.c * x.v) / p.m}", "p.k * x.v) / p.m}"),
     "^dynamics: unknown parameter 'k' in an expression \\(the parameters: m, c\\)$"),
    (('"m": (1.0, 0.9, 1.1, "kg")', '"m": (1.2, 0.9, 1.1, "kg")'),
     "^parameters.m: nominal 1.2 lies outside its box \\[0.9, 1.1\\]$"),
    (('"m": (1.0, 0.9, 1.1, "kg")', '"m": (1.0, "low", 1.1, "kg")'),
     "^parameters.m.lower: expected a number, got 'low'$"),
    (('x0 = {"x": 0.0, "v": 0.0}', 'x0 = {"x": 0.0}'), "^x0: no initial value for state 'v' \\(states: x, v\\)$"),
    (("time = (0.0, 3.0, 0.01)", "time = (0.0, 3.0, 0.007)"),
     "^time.dt: tf - t0 = 3 must be a whole number of steps of 0.007$"),
    (("    return {\"F\": -10 * (x.x - 0.1 * m.sin(t)) - 4 * x.v}",
      "    return {\"F\": -10 * x.x if x.x > 0 else 0.0}"), "^control: branches on an expression"),
    (('outputs = {"force": "N"}', 'outputs = {}'), "^outputs: expected a dict of at least one name"),
])
def test_a_mistake_in_a_model_is_one_line_naming_the_key(edit, message):
    with pytest.raises(M.ModelError, match=message):
        M.trace(M.declarations(_namespace(MSD.replace(*edit)), "msd"))


def test_a_missing_function_is_named():
    source = MSD[:MSD.index("def dynamics")] + MSD[MSD.index("def output"):]
    with pytest.raises(M.ModelError, match="^dynamics: missing \\(a model file defines states, parameters"):
        M.declarations(_namespace(source), "msd")
