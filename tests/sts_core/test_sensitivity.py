"""The batched integrator of `eq:Nonlinear` with `eq:sensitivity system`: accuracy against SciPy and
finite differences, the compiled kernels against the NumPy equations, failure handling."""

import ctypes

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sts_core import Status, integrate, latin_hypercube
from sts_core.systems.sts import codegen


def test_nominal_closed_loop_follows_the_reference(problem):
    cl = problem.closed_loop
    sol = integrate(cl, problem.box.nominal, problem.t_eval, rtol=problem.rtol, atol=problem.atol)
    x_hat = cl.reference(problem.t_eval)[0]
    # x(t; p̂) = x̂(t) exactly in exact arithmetic; measured 2.7e-11 rad at rtol 1e-8.
    assert np.abs(sol.x[0] - x_hat).max() < 1e-8
    assert sol.status[0] == Status.SUCCESS


def test_compiled_kernels_match_numpy_equations(problem):
    cl = problem.closed_loop
    rng = np.random.default_rng(3)
    P = latin_hypercube(problem.box, 40, 3)
    for t in (0.0, 1.3, 3.3, 3.4999):
        sched = cl.schedule(np.array(t))
        X = sched[0] + rng.normal(scale=0.02, size=(40, 6))
        S = rng.normal(size=(40, 6, 12))
        value, jx, jp = cl.rhs_and_jacobians(sched, X, P)
        expected = np.concatenate([value, (jx @ S + jp).reshape(40, -1)], axis=1)
        got = cl.sensitivity_rhs(sched, np.concatenate([X, S.reshape(40, -1)], axis=1), P)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        np.testing.assert_allclose(cl.rhs(sched, X, P), cl.rhs_reference(sched, X, P), rtol=1e-12, atol=1e-9)


def _scipy_reference(cl, p, t_eval, y0):
    """Per-sample solve_ivp (SciPy's DOP853 at rtol 1e-11) of [x; vec S] — the same right-hand side
    (the compiled kernel, itself checked against the NumPy equations above), another integrator."""

    def fun(t, y):
        return cl.sensitivity_rhs(cl.schedule(np.array(t)), y[None], p[None])[0]

    sol = solve_ivp(fun, (t_eval[0], t_eval[-1]), y0, method="DOP853", t_eval=t_eval, rtol=1e-11, atol=1e-13)
    assert sol.success
    return sol.y.T


# The largest error in S relative to each component's scale, measured at rtol 1e-8 over both windows: with
# error_control "all" 2.9e-8 (DOP853) and 2.1e-7 (Dormand–Prince 5(4)); with "state", where S follows x's
# steps (44 and 106 steps in the windows against 57 and 145), 2.7e-7 and 2.6e-6. In x: at most 6e-9.
S_LIMIT = {("dop853", "all"): 2e-7, ("dopri5", "all"): 2e-6, ("dop853", "state"): 2e-6, ("dopri5", "state"): 1e-5}


@pytest.mark.parametrize("method, error_control", sorted(S_LIMIT))
def test_batched_integrator_matches_solve_ivp(problem, method, error_control):
    """Two windows of the horizon, each from a common initial state: the start, and the end with the
    terminal layer of the gain. (The whole horizon at rtol 1e-11 takes minutes in SciPy; measured
    once for the note of issue 2: DOP853 at rtol 1e-8 agrees to 6e-11 in x and 7e-8 in S, relative
    to each component's scale, and to 1.3e-12 rad in x at tf.)"""
    cl = problem.closed_loop
    P = latin_hypercube(problem.box, 3, 11)
    t = problem.t_eval
    for window in (t[:21], t[-21:]):
        start = (integrate(cl, P, t[t <= window[0]], rtol=1e-10, atol=1e-12, error_control="all")
                 if window[0] > 0 else None)
        y0 = (np.concatenate([cl.x0, np.zeros(72)])[None].repeat(3, 0) if start is None else
              np.concatenate([start.x[:, -1], start.S_x[:, -1].reshape(3, -1)], axis=1))
        sol = integrate(cl, P, window, y0=y0, rtol=problem.rtol, atol=problem.atol, method=method,
                        error_control=error_control)
        assert np.all(sol.status == Status.SUCCESS)
        ref = _scipy_reference(cl, P[1], window, y0[1])
        ours = np.concatenate([sol.x[1], sol.S_x[1].reshape(len(window), -1)], axis=1)
        rel = np.abs(ours - ref) / np.abs(ref).max(axis=0).clip(1e-12)
        assert rel[:, :6].max() < 1e-7, rel[:, :6].max()
        assert rel.max() < S_LIMIT[method, error_control], rel.max()


def test_error_control_of_the_state_alone_takes_fewer_steps_and_rejects_a_bad_value(problem):
    """S on x's steps: fewer steps than with S's error controlled too; a bad value is refused by name."""
    cl = problem.closed_loop
    P = latin_hypercube(problem.box, 3, 11)
    t = problem.t_eval[:21]
    state, both = (integrate(cl, P, t, error_control=e) for e in ("state", "all"))
    assert state.n_steps + state.n_rejected < both.n_steps + both.n_rejected
    x_only = integrate(cl, P, t, sensitivities=False)
    assert (state.n_steps, state.n_rejected) == (x_only.n_steps, x_only.n_rejected)  # the same control
    with pytest.raises(ValueError, match="error_control: expected one of \\['state', 'all'\\], got 'S'"):
        integrate(cl, P, t, error_control="S")


def test_sensitivities_match_finite_differences_of_trajectories(problem):
    cl = problem.closed_loop
    p0 = latin_hypercube(problem.box, 1, 5)[0]
    t_eval = problem.t_eval

    def central(f):
        h = f * problem.box.width
        P = np.vstack([p0 + np.diag(h), p0 - np.diag(h)])
        x = integrate(cl, P, t_eval, sensitivities=False, rtol=1e-13, atol=1e-15).x
        return np.moveaxis((x[:12] - x[12:]) / (2 * h)[:, None, None], 0, -1)  # (T, state, param)

    # Every sample steps on its own, so the two trajectories' integration errors (~2e-12) no longer cancel in
    # the difference: steps of 2 % and 4 % of the width keep that noise near 1e-7, and Richardson's
    # extrapolation removes the h² truncation the wide steps bring.
    fd = (4 * central(0.02) - central(0.04)) / 3
    sol = integrate(cl, p0, t_eval, rtol=1e-10, atol=1e-12)
    scale = np.abs(fd).max(axis=0, keepdims=True)
    rel = np.abs(sol.S_x[0] - fd) / np.where(scale > 0, scale, 1.0)
    # Measured 1.2e-6 (h⁴ truncation, the noise divided by 2h, and S's own integration error at 1e-10).
    assert rel.max() < 1e-5, rel.max()


class Riccati1D:
    """ẋ = p1 x² − p2 x, x(0) = 1: blows up in finite time when p1 > p2 (a sample that must fail)."""

    x0 = np.ones(1)
    n_x = 1
    n_p = 2

    def schedule(self, t):
        return (np.asarray(t),)

    def rhs(self, sched, x, p):
        return p[:, :1] * x**2 - p[:, 1:] * x

    def rhs_and_jacobians(self, sched, x, p):
        value = self.rhs(sched, x, p)
        jx = (2 * p[:, :1] * x - p[:, 1:])[:, :, None]
        jp = np.stack([x**2, -x], axis=-1)
        return value, jx, jp


def test_generic_system_analytic_solution_and_sensitivity():
    """x(t) = p2 / (p1 + (p2 − p1) e^{p2 t}); S = ∂x/∂p against the closed form (generic Jacobian path)."""
    system = Riccati1D()
    P = np.array([[0.2, 1.0], [0.5, 2.0], [0.0, 0.7]])
    t = np.linspace(0, 2, 41)
    sol = integrate(system, P, t, rtol=1e-10, atol=1e-12)
    p1, p2 = P[:, :1], P[:, 1:]
    e = np.exp(p2 * t)
    x = p2 / (p1 + (p2 - p1) * e)
    dx_dp1 = -p2 * (1 - e) / (p1 + (p2 - p1) * e) ** 2
    dx_dp2 = ((p1 + (p2 - p1) * e) - p2 * (e + (p2 - p1) * t * e)) / (p1 + (p2 - p1) * e) ** 2
    np.testing.assert_allclose(sol.x[..., 0], x, rtol=1e-8)
    np.testing.assert_allclose(sol.S_x[..., 0, 0], dx_dp1, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(sol.S_x[..., 0, 1], dx_dp2, rtol=1e-7, atol=1e-10)


def test_a_failing_sample_is_recorded_and_the_others_finish():
    system = Riccati1D()
    # p = (2, 1) blows up at t = ln 2 ≈ 0.69; the other two are regular.
    P = np.array([[0.2, 1.0], [2.0, 1.0], [0.5, 2.0]])
    t = np.linspace(0, 2, 21)
    sol = integrate(system, P, t, rtol=1e-8, atol=1e-10)
    assert sol.status[1] in (Status.NONFINITE, Status.STEP_SIZE_COLLAPSE)
    assert sol.status[0] == sol.status[2] == Status.SUCCESS
    reached = t < np.log(2) - 0.05
    assert np.all(np.isfinite(sol.x[1, reached])) and np.all(np.isnan(sol.x[1, t > np.log(2)]))
    ok = integrate(system, P[[0, 2]], t, rtol=1e-8, atol=1e-10)
    # The batch shares its step sizes, so the others' results depend on the failed sample's steps
    # before it failed — at round-off level (measured 3e-14), far below the tolerance.
    np.testing.assert_allclose(sol.x[[0, 2]], ok.x, rtol=1e-10)


def test_bad_arguments_are_refused(problem):
    cl = problem.closed_loop
    with pytest.raises(ValueError, match="t_eval"):
        integrate(cl, problem.box.nominal, np.array([0.0, 0.2, 0.1]))
    with pytest.raises(ValueError, match="method"):
        integrate(cl, problem.box.nominal, problem.t_eval, method="euler")
    with pytest.raises(ValueError, match="p:"):
        integrate(cl, np.ones((2, 11)), problem.t_eval)


def test_generated_kernels_are_up_to_date():
    assert codegen.TARGET.read_text() == codegen.generate(), "run: python -m sts_core.systems.sts.codegen"


class _PythonStages:
    """The STS closed loop without its C callbacks: the integrator's Python step (stage by stage), on
    the compiled schedule's values."""

    def __init__(self, loop):
        self.loop, self.n_x, self.n_p, self.x0 = loop, loop.n_x, loop.n_p, loop.x0

    def schedule(self, t):  # the time axes in front, as ParametricSystem.schedule (each sample has its own times)
        shape = np.shape(t)
        rows = self.loop.stage_schedule(np.ravel(t))
        return rows[:, :6].reshape(shape + (6,)), rows[:, 6:10].reshape(shape + (4,)), rows[:, 10:].reshape(shape + (4, 6))

    def rhs(self, sched, x, p):
        return self.loop.rhs(sched, x, p)

    def sensitivity_rhs(self, sched, Y, p):
        return self.loop.sensitivity_rhs(sched, Y, p)


class _CompiledStepOnly:
    """The STS closed loop without its compiled schedule: the compiled step inside the Python step loop."""

    def __init__(self, loop):
        self.loop = loop

    def __getattr__(self, name):
        if name == "compiled_schedule":
            raise AttributeError(name)
        return getattr(self.loop, name)


# the serial and the threaded compiled step; a first step too long for the tolerance, rejected (the first point's
# f, computed before it, must be kept for the next try: it was not, once)
@pytest.mark.parametrize("n, first_step", [(3, 1e-4), (70, 1e-4), (3, 0.5)])
def test_the_compiled_integration_and_step_are_the_python_step_bit_for_bit(problem, n, first_step):
    """The whole loop compiled (stages and schedule as C callbacks), the compiled step in the Python loop,
    and the stage-by-stage Python step: the same bits, step counts and statuses, a failing sample included."""
    cl = problem.closed_loop
    assert hasattr(cl, "compiled_stages") and hasattr(cl, "compiled_schedule")
    P = latin_hypercube(problem.box, n, 5)
    P[1, 2] = np.nan  # a sample that fails: the active set shrinks in all three
    t = problem.t_eval[:60]
    threads = numba.get_num_threads()

    def one_thread(system, sens):  # the compiled loop runs on one thread (on more, a large batch keeps the Python loop)
        numba.set_num_threads(1)
        try:
            return integrate(system, P, t, sensitivities=sens, first_step=first_step)
        finally:
            numba.set_num_threads(threads)

    for sens in (False, True):
        slow = integrate(_PythonStages(cl), P, t, sensitivities=sens, first_step=first_step)
        if first_step > 1e-3:
            assert slow.n_rejected >= len(P) - 1  # each sample's first step was rejected
        for fast in (one_thread(cl, sens), integrate(cl, P, t, sensitivities=sens, first_step=first_step),
                     integrate(_CompiledStepOnly(cl), P, t, sensitivities=sens, first_step=first_step)):
            np.testing.assert_array_equal(fast.x, slow.x)
            np.testing.assert_array_equal(fast.status, slow.status)
            assert fast.status[1] != Status.SUCCESS
            assert (fast.n_steps, fast.n_rejected, fast.n_rhs) == (slow.n_steps, slow.n_rejected, slow.n_rhs)
            if sens:
                np.testing.assert_array_equal(fast.S_x, slow.S_x)


def test_a_samples_trajectory_depends_on_its_parameters_alone_not_on_its_batch(problem):
    """Each sample steps on its own: sample k integrated in a batch of 70 (the threaded loop), in a batch of 5
    (serial) in another order, and alone gives the same bits of x and S, and the same step count (the rule
    that makes results identical across chunk sizes and worker counts)."""
    P = latin_hypercube(problem.box, 70, 11)
    t = problem.t_eval[:80]
    ref = integrate(problem.closed_loop, P, t)
    for rows in ([40, 3, 17, 69, 0], [17], [69]):
        sol = integrate(problem.closed_loop, P[rows], t)
        np.testing.assert_array_equal(sol.x, ref.x[rows])
        np.testing.assert_array_equal(sol.S_x, ref.S_x[rows])
        np.testing.assert_array_equal(sol.steps, ref.steps[rows])
    assert len(set(ref.steps)) > 1  # the samples do differ in their steps


def test_the_compiled_integration_stops_at_max_steps_like_the_python_loop(problem):
    P = latin_hypercube(problem.box, 4, 2)
    fast = integrate(problem.closed_loop, P, problem.t_eval, max_steps=50)
    slow = integrate(_PythonStages(problem.closed_loop), P, problem.t_eval, max_steps=50)
    assert np.all(fast.status == Status.MAX_STEPS) and fast.n_steps + fast.n_rejected == 50 * len(P)  # each its own
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_array_equal(fast.x, slow.x)  # the times reached before the budget ran out; NaN after


@pytest.mark.parametrize("gain", [None, "authors-tcst"])
def test_compiled_schedule_rows_are_the_numpy_schedule(gain):
    """x̂ and û bit for bit (scipy's PPoly evaluation order), K to round-off (another product order)."""
    from workflow.config import RunConfig

    cl = RunConfig.from_dict({"lqr": {"gain": gain}} if gain else {}).description.system
    t = np.concatenate([np.random.default_rng(0).uniform(0, 3.5, 3000), [0.0, 3.5, 3.5 - 1e-9, -1.0, 4.0],
                        cl.reference.breaks])
    rows = cl.stage_schedule(t)
    fn, data, width = cl.compiled_schedule  # the C callback of the compiled integration: the same rows, bit for bit
    c_rows = np.empty((len(t), width))
    ptr = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in (t, data, c_rows)]
    fn.ctypes(len(t), *ptr)
    np.testing.assert_array_equal(c_rows, rows)
    x_hat, u_hat, K = cl.schedule(t)
    np.testing.assert_array_equal(rows[:, :6], x_hat)
    np.testing.assert_array_equal(rows[:, 6:10], u_hat)
    assert np.abs(rows[:, 10:] - K.reshape(len(t), -1)).max() <= 1e-15 * np.abs(K).max()
