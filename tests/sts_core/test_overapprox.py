"""Proposition 1 (`eq:param bounds for OA`) on systems with known reachable sets.

(a) affine system, sign-stable sensitivity: Proposition 1 equals the exact interval hull (2^n_p
    corners) to 1e-9 and is tight everywhere;
(b) nonlinear system whose sensitivities change sign over the box, with exact (closed-form)
    sensitivity bounds: d ≠ 0 somewhere and every parameter of the box lands inside [r̲, r̄];
(c) one simulation per distinct vertex gives the same r̲, r̄ as one per (t, i, lower/upper).
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sts_core.bounds import sampled_bounds
from sts_core.overapprox import (distinct_vertices, over_approximate, over_approximate_naive, proposition1,
                                 vertex_parameters)
from sts_core.sensitivity import integrate

from .toy_systems import AffineSystem, SineSystem, serial_numba  # noqa: F401 (fixture)

RTOL, ATOL = 1e-12, 1e-14

pytestmark = pytest.mark.usefixtures("serial_numba")


def _lhs(lower, upper, n, seed):
    from scipy.stats import qmc
    return qmc.scale(qmc.LatinHypercube(d=len(lower), rng=np.random.default_rng(seed)).random(n), lower, upper)


def _simulator(system, t):
    def evaluate(V):
        sol = integrate(system, V, t, sensitivities=False, rtol=RTOL, atol=ATOL)
        assert np.all(sol.status == 0)
        return sol.x
    return evaluate


# ---------------------------------------------------------------------------------------------- unit

def test_vertex_parameters_follow_the_sign_of_the_centre():
    L = np.array([[[1.0, -3.0, -1.0, -2.0]]])  # centres: 1.5 ≥ 0, −1 < 0, 0 ≥ 0, −0.5 < 0
    U = np.array([[[2.0, 1.0, 1.0, 1.0]]])
    lo, up = np.array([0.0, 10.0, 20.0, 30.0]), np.array([1.0, 11.0, 21.0, 31.0])
    pl, pu, d = vertex_parameters(L, U, lo, up)
    np.testing.assert_array_equal(pl[0, 0], [0.0, 11.0, 20.0, 31.0])
    np.testing.assert_array_equal(pu[0, 0], [1.0, 10.0, 21.0, 30.0])
    np.testing.assert_array_equal(d[0, 0], [0.0, 1.0, -1.0, 1.0])  # min(0, S̲) | max(0, S̄)
    r_lo, r_up, tight = proposition1(np.array([[5.0]]), np.array([[7.0]]), pl, pu, d)
    corr = 0 * -1 + 1 * 1 + (-1) * (-1) + 1 * 1  # dⁱ·(π̲ⁱ − π̄ⁱ) = 3
    assert r_lo[0, 0] == 5.0 - corr and r_up[0, 0] == 7.0 + corr and not tight[0]


def test_bad_bounds_are_refused():
    lo, up = np.zeros(2), np.ones(2)
    with pytest.raises(ValueError, match="S_lower > S_upper"):
        vertex_parameters(np.ones((1, 1, 2)), np.zeros((1, 1, 2)), lo, up)
    with pytest.raises(ValueError, match="finite"):
        vertex_parameters(np.full((1, 1, 2), np.nan), np.ones((1, 1, 2)), lo, up)
    with pytest.raises(ValueError, match="p_lower"):
        vertex_parameters(np.zeros((1, 1, 2)), np.ones((1, 1, 2)), up, lo)
    with pytest.raises(ValueError, match="non-finite"):  # a failed vertex simulation is not ignored
        over_approximate(np.zeros((2, 1, 2)), np.ones((2, 1, 2)), lo, up, lambda V: np.full((len(V), 2, 1), np.nan))


# ---------------------------------------------------------------------------------------------- (a)

def test_affine_system_is_tight_and_exact():
    sys_, t = AffineSystem(), np.linspace(0.0, 6.0, 61)
    P = _lhs(sys_.lower, sys_.upper, 5, seed=0)
    sol = integrate(sys_, P, t, rtol=RTOL, atol=ATOL)
    # the sensitivity does not depend on p, and the integrator reproduces the closed form
    A_inv = np.linalg.inv(sys_.A)
    from scipy.linalg import expm
    S_exact = np.stack([A_inv @ (expm(sys_.A * ti) - np.eye(2)) @ sys_.B for ti in t])
    np.testing.assert_allclose(sol.S_x, np.broadcast_to(S_exact, sol.S_x.shape), atol=1e-10)
    L, U = sampled_bounds(sol.S_x)
    oa = over_approximate(L, U, sys_.lower, sys_.upper, _simulator(sys_, t))
    hull = sys_.exact(t, sys_.corners())
    np.testing.assert_allclose(oa.lower, hull.min(axis=0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(oa.upper, hull.max(axis=0), rtol=0, atol=1e-9)
    assert oa.tight.all() and not oa.inverted.any()
    assert oa.n_vertices <= 2**sys_.n_p < oa.n_naive == 2 * 61 * 2


# ---------------------------------------------------------------------------------------------- (b)

T_SINE = np.linspace(0.0, 4.0, 81)


@pytest.fixture(scope="module")
def sine_oa():
    sys_ = SineSystem()
    L, U = sys_.exact_sensitivity_bounds(T_SINE)
    return sys_, over_approximate(L, U, sys_.lower, sys_.upper, _simulator(sys_, T_SINE))


def test_sine_system_sensitivities_and_their_exact_bounds():
    sys_ = SineSystem()
    P = _lhs(sys_.lower, sys_.upper, 16, seed=1)
    sol = integrate(sys_, P, T_SINE, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(sol.x, sys_.exact(T_SINE, P), atol=1e-10)
    np.testing.assert_allclose(sol.S_x, sys_.exact_sensitivity(T_SINE, P), atol=1e-9)
    # the closed-form bounds contain a dense sample and are approached by it
    L, U = sys_.exact_sensitivity_bounds(T_SINE)
    g = np.stack(np.meshgrid(np.linspace(1.0, 2.0, 201), np.linspace(0.5, 1.5, 201)), -1).reshape(-1, 2)
    Ls, Us = sampled_bounds(sys_.exact_sensitivity(T_SINE, g))
    assert np.all(L <= Ls + 1e-12) and np.all(Us <= U + 1e-12)
    assert np.max(Ls - L) < 2e-3 and np.max(U - Us) < 2e-3
    # and the sensitivities change sign inside the box
    assert np.any((L < 0) & (U > 0))


def test_sine_system_needs_the_compensation_term(sine_oa):
    _, oa = sine_oa
    assert np.any(oa.d != 0) and not oa.tight.all() and oa.tight[0]
    assert not oa.inverted.any()


@settings(max_examples=200, deadline=None, derandomize=True)
@given(p1=st.floats(1.0, 2.0), p2=st.floats(0.5, 1.5))
def test_sine_system_every_parameter_inside(sine_oa, p1, p2):
    sys_, oa = sine_oa
    x = sys_.exact(T_SINE, np.array([[p1, p2]]))[0]
    tol = 1e-8  # integration error of the vertex simulations
    assert np.all(oa.lower - tol <= x), np.max(oa.lower - x)
    assert np.all(x <= oa.upper + tol), np.max(x - oa.upper)


def test_sine_system_over_approximation_is_not_absurd(sine_oa):
    """Valid but not loose: width within a small factor of the hull of a dense sample."""
    sys_, oa = sine_oa
    g = np.stack(np.meshgrid(np.linspace(1.0, 2.0, 101), np.linspace(0.5, 1.5, 101)), -1).reshape(-1, 2)
    X = sys_.exact(T_SINE, g)
    assert np.all(oa.lower <= X.min(axis=0) + 1e-8) and np.all(X.max(axis=0) <= oa.upper + 1e-8)
    hull = X.max(axis=0) - X.min(axis=0)
    ratio = (oa.upper - oa.lower)[1:] / hull[1:]
    assert np.all(ratio >= 1 - 1e-6) and np.max(ratio) < 10.0  # measured: 1 (tight times) to 6.2


# ---------------------------------------------------------------------------------------------- (c)

def test_distinct_vertices_give_the_naive_result(sine_oa):
    sys_ = SineSystem()
    L, U = sys_.exact_sensitivity_bounds(T_SINE)
    evaluate = lambda V: sys_.exact(T_SINE, V)  # deterministic per row
    dedup = over_approximate(L, U, sys_.lower, sys_.upper, evaluate)
    naive = over_approximate_naive(L, U, sys_.lower, sys_.upper, evaluate, batch_size=1)
    np.testing.assert_array_equal(dedup.lower, naive.lower)
    np.testing.assert_array_equal(dedup.upper, naive.upper)
    assert naive.n_vertices == naive.n_naive == 2 * T_SINE.size * 2
    assert dedup.n_vertices < dedup.n_naive and dedup.n_vertices <= 4
    # the simulated (integrated) version agrees with the closed form to integration accuracy
    np.testing.assert_allclose(sine_oa[1].lower, dedup.lower, atol=1e-9)


def test_distinct_vertices_random_bounds():
    rng = np.random.default_rng(5)
    T, n_out, n_p = 40, 3, 5
    a, b = rng.normal(size=(2, T, n_out, n_p))
    L, U = np.minimum(a, b), np.maximum(a, b)
    lo, up = -rng.uniform(1, 2, n_p), rng.uniform(1, 2, n_p)
    W = rng.normal(size=(n_p, n_out))
    t = np.linspace(0, 1, T)

    def evaluate(V):  # a smooth nonlinear "trajectory" (m, T, n_out)
        return np.sin(np.einsum("mp,po->mo", V, W)[:, None, :] * (1 + t[None, :, None]))

    pl, pu, d = vertex_parameters(L, U, lo, up)
    verts, il, iu = distinct_vertices(pl, pu)
    np.testing.assert_array_equal(verts[il], pl)
    np.testing.assert_array_equal(verts[iu], pu)
    assert len(np.unique(verts, axis=0)) == len(verts) <= 2**n_p
    dedup = over_approximate(L, U, lo, up, evaluate)
    naive = over_approximate_naive(L, U, lo, up, evaluate)
    np.testing.assert_array_equal(dedup.lower, naive.lower)
    np.testing.assert_array_equal(dedup.upper, naive.upper)
    np.testing.assert_array_equal(dedup.tight, naive.tight)
    assert dedup.n_vertices < dedup.n_naive == 2 * T * n_out
