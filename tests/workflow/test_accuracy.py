"""The pipeline's path (compiled kernels and step, the configured tolerances) against an independent
one (solve_ivp on the NumPy model, complex-step stacking, Proposition 1 written out): the
over-approximations agree to 1e-6 of their width (the accuracy target).

A shortened horizon (tf = 1 s; the LQR's terminal layer is at the end of any horizon, so it is
included) and 2 samples keep this to ~10 s; `sts-reach bench` runs the full horizon."""

import numpy as np

from sts_core import integrate
from workflow.accuracy import accuracy_check, complex_step_values, solve_ivp_trajectories
from workflow.config import RunConfig

from .conftest import sts_reach


def test_fast_path_bounds_within_1e_6_of_their_width():
    config = RunConfig.from_dict({"motion": {"tf": 1.0}})
    result = accuracy_check(config, n_samples=2, rtol=1e-11, atol=1e-13)
    assert result["meets_target"], result["max_difference_over_width"]
    # the two paths do differ (the check is not comparing a path with itself), and by more than
    # round-off: the fast path's rtol 1e-8 shows
    assert 1e-11 < result["worst"] < 1e-6
    assert result["vertices"]["fast"] == result["vertices"]["reference"] > 0


def test_the_reference_path_is_independent_and_agrees_entry_by_entry():
    """solve_ivp on the NumPy model against the compiled integrator, and the complex-step S^y, S^u
    against the description's chain rule (eq:sensitivity y, eq:sensitivity u reduced)."""
    config = RunConfig.from_dict({"motion": {"tf": 0.3}})
    pr, d = config.problem, config.description
    P = np.stack([pr.box.lower, pr.box.upper, pr.box.nominal])
    x, S_x = solve_ivp_trajectories(pr.closed_loop, P, pr.t_eval, True, 1e-11, 1e-13)
    fast = integrate(d.system, P, pr.t_eval, rtol=1e-11, atol=1e-13)
    assert np.abs(x - fast.x).max() < 1e-8 and np.abs(S_x - fast.S_x).max() < 1e-6 * np.abs(S_x).max()
    V, S = complex_step_values(pr.closed_loop, pr.t_eval, x, S_x, P)
    values, u = d.values(x, P), d.slices["u"]
    np.testing.assert_allclose(V[..., :u.start], values[..., :u.start], rtol=1e-13, atol=1e-12)  # x and y
    # u: the run reads the gain K(t) of eq:LQRgain from its cubic Hermite table (sts_core.hermite), the reference
    # path evaluates R⁻¹B2ᵀP(t) itself: 2.4e-6 N·m apart at most, 2e-9 of |u|
    assert np.abs(V[..., u] - values[..., u]).max() < 1e-8 * np.abs(V[..., u]).max()
    stacked = d.stacked_sensitivities(x, S_x, P)
    assert np.abs(S - stacked).max() < 1e-8 * np.abs(stacked).max()  # S^u through the tabulated K: 2.0e-10 of it


def test_bench_refuses_a_bad_sample_count_naming_the_option():
    proc = sts_reach("bench", "--samples", "0", check=False)
    assert proc.returncode == 2 and "--samples must be positive" in proc.stderr
    proc = sts_reach("bench", "--accuracy-samples", "-1", check=False)
    assert proc.returncode == 2 and "--accuracy-samples must be non-negative" in proc.stderr
