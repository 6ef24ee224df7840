"""Model files traced with sympy (sts_core.modelling): the declarations' checks, the derived equations
against a hand derivation, the compiled kernels against the NumPy path, and a model with a Piecewise
control and a tabulated signal against its closed-form solution."""

import importlib.util
import sys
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
    sys.modules[path.stem] = module  # as workflow.model_file does: numba's cache re-imports the module by name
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
    programs = [eq.jacobian(list(getattr(eq, m)), (*eq.x, *eq.p)) for m in ("phi", "zeta", "u")]
    assert not any(e.has(sp.DiracDelta) for prog in programs for e in prog.outputs)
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


@pytest.mark.parametrize("reference, message", [
    ("reference_motion = 0.1", "^reference_motion: must be a function, got 0.1$"),
    ("def reference_motion(t, m):\n    return {\"w\": m.sin(t)}\n",
     "^reference_motion: 'w' is not a state, output or input of the model \\(its states, outputs and inputs: x, v, force, F\\)$"),
    ("def reference_motion(t, m):\n    return [m.sin(t)]\n", "^reference_motion: must return a dict name -> expression, got list$"),
    ("def reference_motion(t, m):\n    return {\"x\": m.log(t - t)}\n", "^reference_motion: 'x' is not finite"),
])
def test_a_mistake_in_a_reference_motion_is_one_line_naming_it(reference, message):
    with pytest.raises(M.ModelError, match=message):
        M.trace(M.declarations(_namespace(MSD + "\n" + reference), "msd"))


def test_a_reference_is_evaluated_on_the_grid_and_is_part_of_the_identity_not_of_the_kernels():
    """reference_motion(t, m) for x only: x_ref = 0.1 sin t on the time grid, NaN for v; the model's identity changes
    with it (a store of another reference is another model's), its kernels' structure does not."""
    plain = M.trace(M.declarations(_namespace(MSD), "msd"))
    eq = M.trace(M.declarations(_namespace(MSD + "\ndef reference_motion(t, m):\n    return {\"x\": 0.1 * m.sin(t)}\n"),
                                "msd"))
    assert eq.identity != plain.identity and eq.structure == plain.structure
    d = M.model_description(eq)
    dims, values, _, _ = d.extra_reference["x_ref"]
    t = eq.declarations.t_eval
    assert dims == ("time", "state") and set(d.extra_reference) == {"x_ref"}
    np.testing.assert_allclose(values[:, 0], 0.1 * np.sin(t), rtol=0, atol=1e-15)
    assert np.isnan(values[:, 1]).all()
    assert M.model_description(plain).extra_reference == {}
    # a helper of the model's own named `reference` (as the shipped pendulum's) is no declaration
    helper = M.trace(M.declarations(_namespace(MSD + "\ndef reference(t, m):\n    return (0.1, 0.2)\n"), "msd"))
    assert helper.reference == {}


def test_a_missing_function_is_named():
    source = MSD[:MSD.index("def dynamics")] + MSD[MSD.index("def output"):]
    with pytest.raises(M.ModelError, match="^dynamics: missing \\(a model file defines states, parameters"):
        M.declarations(_namespace(source), "msd")


ARM = textwrap.dedent('''
    states = {"q1": "rad", "q2": "rad", "v1": "rad/s", "v2": "rad/s"}
    parameters = {"m1": (2.0, 1.8, 2.2, "kg"), "m2": (1.5, 1.3, 1.7, "kg"), "q10": (-1.0, -1.05, -0.95, "rad")}
    inputs = {"tau1": "N m", "tau2": "N m"}
    outputs = {"y": "m"}
    time = (0.0, 1.0, 0.01)
    design = {"KP": (60.0, 10.0, 200.0), "KD": (12.0, 2.0, 40.0)}
    L1, L2, G = 0.5, 0.4, 9.81

    def x0(p, m):
        return {"q1": p.q10, "q2": 0.7 + p.q10 ** 2, "v1": 0.0, "v2": 0.0}

    def control(t, x, p, m, d):
        return {"tau1": 20.0 - d.KP * (x.q1 - 0.3 * t) - d.KD * x.v1, "tau2": 5.0 - d.KP * (x.q2 - 0.7) - d.KD * x.v2}

    def terms(x, u, p, m):
        c, h = m.cos(x.q2), p.m2 * L1 * L2 * m.sin(x.q2)
        M = [[(p.m1 + p.m2) * L1**2 + p.m2 * L2**2 + 2 * p.m2 * L1 * L2 * c, p.m2 * L2**2 + p.m2 * L1 * L2 * c],
             [p.m2 * L2**2 + p.m2 * L1 * L2 * c, p.m2 * L2**2]]
        g1 = (p.m1 + p.m2) * G * L1 * m.cos(x.q1) + p.m2 * G * L2 * m.cos(x.q1 + x.q2)
        r = [u.tau1 + h * (2 * x.v1 * x.v2 + x.v2**2) - g1, u.tau2 - h * x.v1**2 - p.m2 * G * L2 * m.cos(x.q1 + x.q2)]
        return M, r

    def dynamics(t, x, u, p, m):
        M, r = terms(x, u, p, m)
        a1, a2 = SOLVE
        return {"q1": x.v1, "q2": x.v2, "v1": a1, "v2": a2}

    def output(t, x, u, p, m):
        return {"y": L1 * m.sin(x.q1) + L2 * m.sin(x.q1 + x.q2)}
''')
SOLVED = ARM.replace("SOLVE", "m.solve(M, r)")
CRAMER = ARM.replace("SOLVE", "((M[1][1] * r[0] - M[0][1] * r[1]) / (M[0][0] * M[1][1] - M[0][1] * M[1][0]),\n"
                              "                  (M[0][0] * r[1] - M[1][0] * r[0]) / (M[0][0] * M[1][1] - M[0][1] * M[1][0]))")


def test_a_linear_solve_gives_the_explicit_inverses_equations_and_jacobians(tmp_path):
    """M(q) q̈ = r by m.solve (a step of its own, differentiated implicitly) against the same arm with M⁻¹ written
    out by Cramer's rule: φ, ∂φ/∂x, ∂φ/∂p to round-off, on both paths, and the integrations alike."""
    solved, cramer = (M.trace(M.declarations(_namespace(src), "arm")) for src in (SOLVED, CRAMER))
    assert len(solved.solves) == 1 and not cramer.solves
    rng = np.random.default_rng(8)
    x = rng.normal(size=(7, 4))
    p = rng.uniform([1.8, 1.3, -1.05], [2.2, 1.7, -0.95], (7, 3))
    sched = (np.float64(0.4), np.float64(60.0), np.float64(12.0))
    a, b = M.SymbolicSystem(solved).rhs_and_jacobians(sched, x, p), M.SymbolicSystem(cramer).rhs_and_jacobians(sched, x, p)
    for got, want in zip(a, b):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    P = rng.uniform([1.8, 1.3, -1.05], [2.2, 1.7, -0.95], (6, 3))
    t = solved.declarations.t_eval
    compiled = integrate(M.SymbolicSystem(solved, _kernels(solved, tmp_path)), P, t, sensitivities=True)
    numpy_path = integrate(M.SymbolicSystem(cramer), P, t, sensitivities=True)
    np.testing.assert_allclose(compiled.S_x, numpy_path.S_x, rtol=0, atol=1e-9)


def test_an_uncertain_initial_state_starts_the_sensitivities_at_its_derivative(tmp_path):
    """x0(p) = (q10, 0.7 + q10², 0, 0): S(t0) = ∂x0/∂p = [[0, 0, 1], [0, 0, 2 q10], 0, 0], on both paths; the
    trajectories start at x0(p), and the sensitivities stay the derivatives of the trajectories (central
    differences in q10 of two integrations)."""
    eq = M.trace(M.declarations(_namespace(SOLVED), "arm"))
    P = np.array([[2.0, 1.5, -1.0], [1.9, 1.6, -0.96]])
    t = eq.declarations.t_eval
    expected = np.zeros((2, 4, 3))
    expected[:, 0, 2], expected[:, 1, 2] = 1.0, 2 * P[:, 2]
    for kernels in (None, _kernels(eq, tmp_path)):
        sol = integrate(M.SymbolicSystem(eq, kernels), P, t, sensitivities=True, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(sol.S_x[:, 0], expected)
        np.testing.assert_array_equal(sol.x[:, 0, :2], np.stack([P[:, 2], 0.7 + P[:, 2] ** 2], axis=1))
        h = 1e-6
        up, down = P.copy(), P.copy()
        up[:, 2] += h
        down[:, 2] -= h
        fd = (integrate(M.SymbolicSystem(eq, kernels), up, t, sensitivities=False, rtol=1e-12, atol=1e-14).x
              - integrate(M.SymbolicSystem(eq, kernels), down, t, sensitivities=False, rtol=1e-12, atol=1e-14).x) / (2 * h)
        np.testing.assert_allclose(sol.S_x[..., 2], fd, rtol=1e-5, atol=1e-6)


def test_design_variables_are_data_a_run_sets_within_their_range(tmp_path):
    """control(t, x, p, m, d) reads KP and KD; [model] design sets them: another closed loop, the same
    equations' structure (the kernels are shared) and identity (the values are the configuration's); a value
    outside its range, or an unknown name, is one line naming the key."""
    nominal = M.trace(M.declarations(_namespace(SOLVED), "arm"))
    stiff = M.trace(M.declarations(_namespace(SOLVED), "arm", {"design": {"KP": 150.0}}))
    assert stiff.declarations.value("KP") == (150.0,) and stiff.declarations.value("KD") == (12.0,)
    assert stiff.structure == nominal.structure and stiff.identity == nominal.identity
    assert M.kernel_source(stiff) == M.kernel_source(nominal)
    x, p = np.array([[0.1, 0.2, 0.0, 0.0]]), np.array([[2.0, 1.5, -1.0]])
    a = M.SymbolicSystem(nominal).rhs(M.SymbolicSystem(nominal).schedule(np.array(0.0)), x, p)
    b = M.SymbolicSystem(stiff).rhs(M.SymbolicSystem(stiff).schedule(np.array(0.0)), x, p)
    assert a[0, 0] == b[0, 0] and a[0, 2] != b[0, 2]
    with pytest.raises(M.ModelError, match=r"^model.design.KP: 300 lies outside its range \[10, 200\]$"):
        M.declarations(_namespace(SOLVED), "arm", {"design": {"KP": 300.0}})
    with pytest.raises(M.ModelError, match=r"^model.design.KI: not a design variable of the model \(its design "
                                           r"variables: KP, KD\)$"):
        M.declarations(_namespace(SOLVED), "arm", {"design": {"KI": 1.0}})


LTI = textwrap.dedent('''
    states = {"x": "m", "v": "m/s"}
    parameters = {"m": (2.0, 1.5, 2.5, "kg")}
    inputs = {"F": "N"}
    outputs = {"x_out": "m"}
    x0 = {"x": 1.0, "v": 0.0}
    time = (0.0, 20.0, 0.05)
    lqr = {"Q": [4.0, 1.0], "R": [0.5], "S": [10.0, 1.0]}

    def nominal_input(t, m):
        return {"F": 0.0}

    def dynamics(t, x, u, p, m):
        return {"x": x.v, "v": u.F / p.m}

    def output(t, x, u, p, m):
        return {"x_out": x.x}
''')


def test_the_lqr_the_tool_designs_is_the_riccati_solution():
    """A double integrator ẋ = v, v̇ = F/m under its LQR (Q, R, S): far from tf, K(t) is the stationary gain of
    the algebraic Riccati equation (scipy's solve_continuous_are); Q_scale scales Q's diagonal; the closed loop
    is u = û − K(t)(x − x̂(t)), with x̂ the open loop at p̂ under û (here at rest at x0)."""
    from scipy.linalg import solve_continuous_are

    def gain(**design):
        decl = M.declarations(_namespace(LTI), "lti", {"design": design} if design else {})
        eq = M.traced(decl)
        return eq, next(s for s in eq.declarations.computed if s.name == "K_lqr")

    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [0.5]])
    for design, Q in (({}, np.diag([4.0, 1.0])), ({"Q_scale": [9.0, 1.0]}, np.diag([36.0, 1.0]))):
        eq, K = gain(**design)
        P = solve_continuous_are(A, B, Q, np.array([[0.5]]))
        np.testing.assert_allclose(K.values[0], (B.T @ P) / 0.5, rtol=1e-6)
    x_hat = next(s for s in eq.declarations.computed if s.name == "x_hat")
    np.testing.assert_allclose(x_hat.values, np.tile([1.0, 0.0], (len(x_hat.t), 1)), atol=1e-12)
    u = M.SymbolicSystem(eq)
    # the closed loop at x = x̂ + e: u = −K(t0) e
    f = u.rhs(u.schedule(np.array(0.0)), np.array([[1.5, 0.0]]), np.array([[2.0]]))
    assert f[0, 1] == pytest.approx(-K.values[0, 0, 0] * 0.5 / 2.0, rel=1e-12)


@pytest.mark.parametrize("edit, message", [
    (("lqr = ", "control = lambda t, x, p, m: {}\nlqr = "), "^control: give control, or nominal_input and lqr"),
    (('"R": [0.5]', '"R": [0.5, 1.0]'), r"^lqr.R: expected a 1x1 matrix or 1 diagonal entries"),
    (('"R": [0.5]', '"R": [-0.5]'), r"^lqr.R: must be positive definite"),
])
def test_a_mistake_in_the_lqr_is_one_line_naming_the_key(edit, message):
    with pytest.raises(M.ModelError, match=message):
        M.traced(M.declarations(_namespace(LTI.replace(*edit)), "lti"))


def test_a_bad_solve_or_initial_state_is_one_line_naming_the_function():
    with pytest.raises(M.ModelError, match=r"^dynamics: m.solve: A must be square and b as long as A"):
        M.trace(M.declarations(_namespace(ARM.replace("SOLVE", "m.solve([M[0]], r)")), "arm"))
    bad_x0 = SOLVED.replace('"q2": 0.7 + p.q10 ** 2', '"q3": 0.7')
    with pytest.raises(M.ModelError, match=r"^x0: 'q3' is not a state of the model"):
        M.trace(M.declarations(_namespace(bad_x0), "arm"))
    with pytest.raises(M.ModelError, match=r"^x0: m.solve is for dynamics, control and output"):
        M.trace(M.declarations(_namespace(SOLVED.replace('"v1": 0.0, "v2": 0.0}', '"v1": m.solve([[1]], [1])[0], "v2": 0.0}')), "arm"))


_THREE_LINK_GAIN = '''
import hashlib, sys
from sts_core import modelling as M
from sts_core.systems import BUILTIN_MODELS
ns = {}
exec(compile(open(BUILTIN_MODELS["three_link"]).read(), "three_link.py", "exec"), ns)
decl = M.design_lqr(M.declarations(ns, "three_link"))
print(hashlib.sha256(next(s for s in decl.computed if s.name == "K_lqr").values.tobytes()).hexdigest())
'''


def test_the_designed_lqr_is_the_same_bits_with_one_blas_thread_or_all():
    """The three-link arm's K(t) in a process with one BLAS thread (OMP_NUM_THREADS=1, as every Dask worker
    runs) and in one with all: the same bits (a worker and the client, or a serial run, close the same loop;
    OpenBLAS's threaded LU, without the design's one-thread limit, gave a K 3e-5 apart, trajectories 1.1e-6)."""
    import os
    import subprocess

    base = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    runs = [subprocess.run([sys.executable, "-c", _THREE_LINK_GAIN], capture_output=True, text=True, check=True,
                           env={**base, **threads}).stdout for threads in ({"OMP_NUM_THREADS": "1"}, {})]
    assert len(runs[0]) == 65 and runs[0] == runs[1]
