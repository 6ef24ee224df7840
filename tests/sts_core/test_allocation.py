"""Control allocation `eq:Allocation`: û = argmin ½‖W_u ξ‖² s.t. A_τ ξ = M θ̈ + F, F_y = ξ[3] ≥ 0.

`allocate` solves it in closed form on the one-dimensional null space of A_τ. It is checked here
against (i) an explicit KKT enumeration of the two possible active sets, (ii) the KKT conditions
themselves (multiplier sign), (iii) a general-purpose solver (SLSQP, tight tolerances), on random
instances with the constraint active and inactive, and then along the paper's reference.
"""

import numpy as np
import pytest
from scipy.optimize import minimize

from sts_core.systems.sts import paper_problem
from sts_core.systems.sts.allocation import allocate
from sts_core.systems.sts.dynamics import _columns, f
from sts_core.systems.sts.closed_forms import compiled_dynamics_values

K = 3  # F_y
PAPER_WEIGHTS = np.array([1.0, 1.0, 10.0, 1.0])


def _objective(xi, w):
    return 0.5 * np.sum((w * xi) ** 2)


def _kkt_enumeration(A, b, w, k=K):
    """Exact solution by enumerating the active sets {} and {k} of the equality-constrained QPs."""
    W2 = np.diag(w**2)

    def eq_qp(C, d):
        n, m = 4, C.shape[0]
        kkt = np.block([[W2, C.T], [C, np.zeros((m, m))]])
        sol = np.linalg.solve(kkt, np.concatenate([np.zeros(n), d]))
        return sol[:n], sol[n:]

    xi, _ = eq_qp(A, b)
    if xi[k] >= 0:
        return xi, False
    C = np.vstack([A, np.eye(4)[k]])
    xi, lam = eq_qp(C, np.append(b, 0.0))
    # W² ξ + Aᵀλ_A + e_k λ_k = 0; the multiplier of ξ_k ≥ 0 is μ = −λ_k and must be ≥ 0
    assert -lam[-1] >= -1e-10
    return xi, True


def _slsqp(A, b, w, k=K):
    """SLSQP on the problem scaled to |b| = 1 (the solution is linear in b), ftol 1e-13.

    At that tolerance SLSQP sometimes stops with status 8 ("positive directional derivative for
    linesearch") at a point that is already optimal to machine precision; it is accepted when the
    point is feasible to 1e-12 (equality) and 1e-9 (sign), which is checked here."""
    scale = np.linalg.norm(b)
    bn = b / scale
    res = minimize(
        lambda z: _objective(z, w), np.zeros(4), jac=lambda z: w**2 * z, method="SLSQP",
        constraints=[{"type": "eq", "fun": lambda z: A @ z - bn, "jac": lambda z: A},
                     {"type": "ineq", "fun": lambda z: z[k], "jac": lambda z: np.eye(4)[k]}],
        options={"ftol": 1e-13, "maxiter": 1000},
    )
    assert res.status in (0, 8), res.message
    assert np.abs(A @ res.x - bn).max() < 1e-12 and res.x[k] > -1e-9
    return res.x * scale


def _instances(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        A = rng.normal(size=(3, 4)) * rng.choice([0.3, 1.0, 3.0])
        if np.linalg.svd(A, compute_uv=False)[-1] < 1e-2 * np.linalg.norm(A):
            continue  # full row rank, well conditioned
        b = rng.normal(size=3) * rng.choice([1.0, 10.0, 100.0])
        w = PAPER_WEIGHTS if len(out) % 2 == 0 else rng.uniform(0.1, 10.0, size=4)
        out.append((A, b, w))
    return out


INSTANCES = _instances(120, seed=20180101)


def test_instances_cover_active_and_inactive_constraint():
    active = [_kkt_enumeration(A, b, w)[1] for A, b, w in INSTANCES]
    assert sum(active) >= 20 and len(active) - sum(active) >= 20


@pytest.mark.parametrize("i", range(len(INSTANCES)))
def test_allocate_matches_kkt_enumeration(i):
    A, b, w = INSTANCES[i]
    xi = allocate(A, b, w, nonnegative=K)
    ref, active = _kkt_enumeration(A, b, w)
    scale = np.abs(b).max()
    np.testing.assert_allclose(A @ xi, b, rtol=0, atol=1e-10 * max(1.0, scale))
    assert xi[K] >= -1e-12
    if active:
        assert xi[K] == 0.0  # the constraint is met exactly, not approximately
    np.testing.assert_allclose(xi, ref, rtol=0, atol=1e-10 * max(1.0, np.abs(ref).max()))
    assert _objective(xi, w) == pytest.approx(_objective(ref, w), rel=1e-10, abs=1e-300)


@pytest.mark.parametrize("i", range(0, len(INSTANCES), 2))  # 60 instances
def test_allocate_matches_slsqp(i):
    A, b, w = INSTANCES[i]
    xi = allocate(A, b, w, nonnegative=K)
    ref = _slsqp(A, b, w)
    assert _objective(xi, w) == pytest.approx(_objective(ref, w), rel=1e-8)
    np.testing.assert_allclose(xi, ref, rtol=0, atol=1e-6 * max(1.0, np.abs(ref).max()))
    # a feasible point can never beat the exact optimum (SLSQP's point is feasible to ~1e-12)
    assert _objective(xi, w) <= _objective(ref, w) * (1 + 1e-9)


@pytest.mark.parametrize("i", range(0, len(INSTANCES), 3))
def test_kkt_conditions_hold(i):
    """W²ξ = Aᵀλ + μ e_k with μ ≥ 0 and μ ξ_k = 0 (solver-independent optimality certificate)."""
    A, b, w = INSTANCES[i]
    xi = allocate(A, b, w, nonnegative=K)
    G = np.column_stack([A.T, np.eye(4)[K]])
    mult, *_ = np.linalg.lstsq(G, w**2 * xi, rcond=None)
    np.testing.assert_allclose(G @ mult, w**2 * xi, rtol=0, atol=1e-9 * max(1.0, np.abs(w**2 * xi).max()))
    mu = mult[-1]
    assert mu >= -1e-9 * max(1.0, np.abs(mult).max())
    assert abs(mu * xi[K]) <= 1e-9 * max(1.0, np.abs(mult).max() * np.abs(xi).max())


def test_allocate_batched_equals_one_by_one():
    A = np.stack([a for a, _, _ in INSTANCES])
    b = np.stack([b for _, b, _ in INSTANCES])
    for w in (PAPER_WEIGHTS, INSTANCES[1][2]):
        batched = allocate(A, b, w)
        single = np.stack([allocate(a, bb, w) for a, bb in zip(A, b)])
        np.testing.assert_allclose(batched, single, rtol=1e-13, atol=1e-13)
    # per-instance weights broadcast over the batch
    W = np.stack([w for _, _, w in INSTANCES])
    batched = allocate(A, b, W)  # (n, 4) weights, one row per instance
    single = np.stack([allocate(a, bb, ww) for a, bb, ww in INSTANCES])
    np.testing.assert_allclose(batched, single, rtol=1e-13, atol=1e-13)


def test_unconstrained_is_weighted_minimum_norm():
    for A, b, w in INSTANCES[:20]:
        xi = allocate(A, b, w, nonnegative=None)
        Winv2 = np.diag(1 / w**2)
        ref = Winv2 @ A.T @ np.linalg.solve(A @ Winv2 @ A.T, b)
        np.testing.assert_allclose(xi, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_other_constrained_index(k):
    for A, b, w in INSTANCES[:30]:
        xi = allocate(A, b, w, nonnegative=k)
        ref, _ = _kkt_enumeration(A, b, w, k=k)
        assert xi[k] >= -1e-12
        np.testing.assert_allclose(xi, ref, rtol=0, atol=1e-10 * max(1.0, np.abs(ref).max()))


def test_infeasible_sign_constraint_raises():
    """If the dynamics fix F_y (null space of A_τ without an F_y component) and it is negative."""
    A = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
    with pytest.raises(ValueError, match="infeasible"):
        allocate(A, np.array([1.0, 2.0, -1.0]), PAPER_WEIGHTS)
    xi = allocate(A, np.array([1.0, 2.0, 3.0]), PAPER_WEIGHTS)  # fixed and positive: fine
    np.testing.assert_allclose(xi, [1.0, 2.0, 0.0, 3.0], atol=1e-14)


# ----------------------------------------------------------------------------- the paper's reference


@pytest.fixture(scope="module")
def problem():
    return paper_problem()


@pytest.fixture(scope="module")
def reference(problem):
    t = problem.t_eval
    x_hat, u_hat = problem.reference.reference(t)  # the exact Reference, not the table
    return t, x_hat, u_hat


def test_reference_input_realises_the_planned_acceleration(problem, reference):
    t, x_hat, u_hat = reference
    p_hat = problem.box.nominal
    theta, dtheta, ddtheta = problem.plan.joints(t)
    np.testing.assert_array_equal(x_hat, np.concatenate([theta, dtheta], axis=1))
    xdot = f(x_hat, p_hat, u_hat)
    np.testing.assert_allclose(xdot[:, 3:], ddtheta, rtol=0, atol=1e-9)
    # the same residual written as in eq:Allocation: A_τ û − (M θ̈ + F)
    vals = compiled_dynamics_values()(*_columns(x_hat, np.broadcast_to(p_hat, (len(t), 12)), u_hat))
    residual = vals["b"] - np.einsum("nij,nj->ni", vals["M"], ddtheta)  # b = A_τ û − F
    scale = np.abs(np.einsum("nij,nj->ni", vals["A"], u_hat)).max()
    assert np.abs(residual).max() <= 1e-12 * scale


def test_reference_input_is_the_allocation_optimum(problem, reference):
    t, x_hat, u_hat = reference
    p_hat = problem.box.nominal
    _, _, ddtheta = problem.plan.joints(t)
    vals = compiled_dynamics_values()(*_columns(x_hat, np.broadcast_to(p_hat, (len(t), 12)), np.zeros((len(t), 4))))
    rhs = np.einsum("nij,nj->ni", vals["M"], ddtheta) - vals["b"]
    for i in range(0, len(t), 10):
        ref, _ = _kkt_enumeration(vals["A"][i], rhs[i], PAPER_WEIGHTS)
        np.testing.assert_allclose(u_hat[i], ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_vertical_force_nonnegative_and_binding_late(problem, reference):
    """F_y ≥ 0 everywhere; it is exactly 0 on t ∈ [3.27, 3.40] s of T_s (measured), where the
    unconstrained minimum-norm F_y is negative."""
    t, x_hat, u_hat = reference
    Fy = u_hat[:, 3]
    assert np.all(Fy >= 0.0)
    window = (t >= 3.27 - 1e-9) & (t <= 3.40 + 1e-9)
    assert np.any(Fy[window] == 0.0)
    zero_times = t[Fy == 0.0]
    np.testing.assert_allclose(zero_times, np.round(np.arange(3.27, 3.405, 0.01), 2), atol=1e-9)
    free = type(problem.reference.reference)(problem.plan, problem.reference.reference.input_weights, None)
    _, u_free = free(t)
    np.testing.assert_array_equal(u_free[:, 3] < 0, Fy == 0.0)
    np.testing.assert_array_equal(u_hat[Fy > 0], u_free[Fy > 0])
    # the tabulated reference splits its pieces exactly at the two switching times (measured
    # 3.26282 s and 3.40242 s), which bracket the zero-F_y grid times
    breaks = problem.reference.breaks
    assert len(breaks) == 4
    assert 3.26 < breaks[1] < 3.27 and 3.40 < breaks[2] < 3.41
