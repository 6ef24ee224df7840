"""Independent check of the printed equations of motion (`eq:EulerLagrange`) with sympy.physics.mechanics.

The three-link planar robot is rebuilt from scratch: an inertial frame N, link frames A (shank),
B (thigh), C (torso) chained by the relative angles q1 (A from N, i.e. from the horizontal),
q2 (B from A), q3 (C from B) about N.z; ankle O fixed, knee K = O + l1·A.x, hip H = K + l2·B.x,
shoulder S = H + l3·C.x, CoMs G_i at lc_i along each link from its proximal joint. Each link is a
RigidBody with mass m_i and central inertia I_i about z. The kinetic-energy part of the
Euler–Lagrange equations comes from LagrangesMethod (no forcelist); the generalised forces of
all loads are computed separately from their virtual work, Q_r = Σ F·∂v_P/∂q̇_r + Σ T·∂ω/∂q̇_r
(partial velocities), and added to the forcing. Nothing of M, F or A_τ is copied from the paper.

Load definitions (these reproduce the paper's A_τ exactly):

* gravity: −m_i g N.y at G_i, g = 9.81;
* τh: the hip actuator, an internal torque pair +τh N.z on link 3 (torso) and −τh N.z on link 2
  (thigh); its virtual work is τh δq3, hence the column [0, 0, 1];
* τs: a torque on link 3 (shoulders) with the *clockwise* sign convention, i.e. the applied
  torque is −τs N.z on link 3 (reaction on the ground, not on another link); its virtual work is
  −τs (δq1 + δq2 + δq3), hence the column [−1, −1, −1];
* (Fx, Fy): the force Fx N.x + Fy N.y applied at the shoulder point S (tip of link 3).

With these loads the mechanics model M_mech q̈ = forcing_mech agrees with the paper's
M θ̈ = A_τ u − F identically (checked symbolically below, and numerically at random points to
1e-10 relative, as required).

The numerical comparisons use a norm-wise relative error per point,
max|a − b| / max|b| (over the entries of the matrix/vector at that point), since individual
entries (e.g. gravity terms at c_123 ≈ 0) may vanish and make entry-wise relative errors
meaningless. For the forcing A_τu − F the scale is max(‖A_τu‖∞, ‖F‖∞), the size of the terms
that are summed, so that cancellation between input and bias forces does not inflate the error.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
import sympy.physics.mechanics as me

from sts_core.systems.sts import dynamics, model

P_NOMINAL = np.array([9.68, 12.59, 44.57, 1.16, 0.52, 2.56, 0.533, 0.406, 0.52, 0.2665, 0.203, 0.26])
N_POINTS = 25
RTOL = 1e-10


# --------------------------------------------------------------------------------------------
# Independent derivation
# --------------------------------------------------------------------------------------------


def _derive_mechanics():
    """Return (M_mech, forcing_mech, A_mech, F_mech) as sympy matrices in model.symbols()."""
    q = me.dynamicsymbols("q1:4")
    qd = me.dynamicsymbols("q1:4", 1)
    m1, m2, m3, I1, I2, I3, l1, l2, l3, lc1, lc2, lc3 = p = sp.symbols("m1:4 I1:4 l1:4 lc1:4", positive=True)
    tau_h, tau_s, Fx, Fy = u = sp.symbols("tau_h tau_s F_x F_y", real=True)
    g = sp.Float(9.81)

    N = me.ReferenceFrame("N")
    A = N.orientnew("A", "Axis", (q[0], N.z))  # shank, absolute angle q1 from the horizontal
    B = A.orientnew("B", "Axis", (q[1], A.z))  # thigh, relative angle q2
    C = B.orientnew("C", "Axis", (q[2], B.z))  # torso, relative angle q3

    O = me.Point("O")  # ankle, fixed
    O.set_vel(N, 0)
    K = O.locatenew("K", l1 * A.x)  # knee
    H = K.locatenew("H", l2 * B.x)  # hip
    S = H.locatenew("S", l3 * C.x)  # shoulder
    G1 = O.locatenew("G1", lc1 * A.x)
    G2 = K.locatenew("G2", lc2 * B.x)
    G3 = H.locatenew("G3", lc3 * C.x)
    for point, base, frame in ((K, O, A), (G1, O, A), (H, K, B), (G2, K, B), (S, H, C), (G3, H, C)):
        point.v2pt_theory(base, N, frame)

    bodies = [
        me.RigidBody(name, com, frame, mass, (me.inertia(frame, 0, 0, inertia), com))
        for name, com, frame, mass, inertia in (
            ("shank", G1, A, m1, I1), ("thigh", G2, B, m2, I2), ("torso", G3, C, m3, I3))
    ]
    lm = me.LagrangesMethod(me.Lagrangian(N, *bodies), q, frame=N)
    lm.form_lagranges_equations()

    # Generalised forces from the virtual work of the loads (partial velocities w.r.t. q̇).
    point_forces = [(G1, -m1 * g * N.y), (G2, -m2 * g * N.y), (G3, -m3 * g * N.y), (S, Fx * N.x + Fy * N.y)]
    frame_torques = [(C, tau_h * N.z - tau_s * N.z), (B, -tau_h * N.z)]
    Q = sp.zeros(3, 1)
    for point, force in point_forces:
        partials = me.partial_velocity([point.vel(N)], qd, N)[0]
        Q += sp.Matrix([force.dot(v) for v in partials])
    for frame, torque in frame_torques:
        partials = me.partial_velocity([frame.ang_vel_in(N)], qd, N)[0]
        Q += sp.Matrix([torque.dot(w) for w in partials])

    # Translate to the project's plain symbols (derivatives first: msubs handles the nesting).
    s = model.symbols()
    subs_state = {**dict(zip(qd, s.dtheta)), **dict(zip(q, s.theta))}
    subs_rest = {**dict(zip(p, s.p)), **dict(zip(u, s.u))}

    def to_plain(expr):
        return me.msubs(expr, subs_state).subs(subs_rest)

    M_mech = to_plain(lm.mass_matrix)
    Q_plain = to_plain(Q)
    forcing_mech = to_plain(lm.forcing) + Q_plain
    A_mech = Q_plain.jacobian(sp.Matrix(s.u))
    # The paper's F is the u-independent part with the opposite sign: M q̈ + F = A_τ u.
    F_mech = -forcing_mech.subs(dict(zip(s.u, [0] * 4)))
    return M_mech, forcing_mech, A_mech, F_mech


@pytest.fixture(scope="module")
def mech():
    s = model.symbols()
    M_mech, forcing_mech, A_mech, F_mech = _derive_mechanics()
    M_paper = model.mass_matrix(s.theta, s.p)
    A_paper = model.input_matrix(s.theta, s.p)
    F_paper = model.force_vector(s.theta, s.dtheta, s.p)
    forcing_paper = A_paper * sp.Matrix(s.u) - F_paper
    args = [*s.theta, *s.dtheta, *s.p, *s.u]
    lam = {name: sp.lambdify(args, expr, modules="numpy")
           for name, expr in dict(M_mech=M_mech, forcing_mech=forcing_mech, A_mech=A_mech, F_mech=F_mech,
                                  M_paper=M_paper, forcing_paper=forcing_paper, A_paper=A_paper,
                                  F_paper=F_paper).items()}
    sym = dict(M_mech=M_mech, forcing_mech=forcing_mech, A_mech=A_mech, F_mech=F_mech, M_paper=M_paper,
               forcing_paper=forcing_paper, A_paper=A_paper, F_paper=F_paper)

    def evaluate(name, x, p, u):
        return np.array(lam[name](*x, *p, *u), dtype=float)

    return sym, evaluate


@pytest.fixture(scope="module")
def points():
    """N_POINTS random (x, p, u): generic angles, moderate rates, p within ±10 % of nominal."""
    rng = np.random.default_rng(20180930)
    theta = rng.uniform(-np.pi, np.pi, size=(N_POINTS, 3))
    dtheta = rng.uniform(-3.0, 3.0, size=(N_POINTS, 3))
    x = np.hstack([theta, dtheta])
    p = P_NOMINAL * rng.uniform(0.9, 1.1, size=(N_POINTS, 12))
    u = rng.uniform(-1.0, 1.0, size=(N_POINTS, 4)) * np.array([150.0, 50.0, 300.0, 400.0])
    return x, p, u


def _rel(a, b, scale=None):
    scale = np.max(np.abs(b)) if scale is None else scale
    return np.max(np.abs(a - b)) / scale


# --------------------------------------------------------------------------------------------
# 1. Mechanics model vs the paper's closed forms
# --------------------------------------------------------------------------------------------


def test_symbolic_identity(mech):
    """Bonus: the differences simplify to exactly zero (trig-expanded), not only numerically."""
    sym, _ = mech
    for a, b in (("M_mech", "M_paper"), ("A_mech", "A_paper"), ("F_mech", "F_paper")):
        diff = (sym[a] - sym[b]).applyfunc(lambda e: sp.simplify(sp.expand(sp.expand_trig(e))))
        assert diff == sp.zeros(*diff.shape), (a, diff)


def test_mass_matrix_matches_paper(mech, points):
    _, ev = mech
    errs = []
    for x, p, u in zip(*points):
        M_mech, M_paper = ev("M_mech", x, p, u), ev("M_paper", x, p, u)
        np.testing.assert_allclose(M_mech, M_mech.T, rtol=0, atol=1e-14 * np.max(np.abs(M_mech)))
        assert np.all(np.linalg.eigvalsh(M_mech) > 0)
        errs.append(_rel(M_mech, M_paper))
    assert max(errs) < RTOL, max(errs)


def test_forcing_matches_paper(mech, points):
    """forcing_mech = A_τu − F, and separately A_mech = A_τ and F_mech = F."""
    _, ev = mech
    err_b, err_A, err_F = [], [], []
    for x, p, u in zip(*points):
        A_paper, F_paper = ev("A_paper", x, p, u), ev("F_paper", x, p, u).ravel()
        scale = max(np.max(np.abs(A_paper @ u)), np.max(np.abs(F_paper)))
        err_b.append(_rel(ev("forcing_mech", x, p, u).ravel(), ev("forcing_paper", x, p, u).ravel(), scale))
        err_A.append(_rel(ev("A_mech", x, p, u), A_paper))
        err_F.append(_rel(ev("F_mech", x, p, u).ravel(), F_paper))
    assert max(err_b) < RTOL, max(err_b)
    assert max(err_A) < RTOL, max(err_A)
    assert max(err_F) < RTOL, max(err_F)


# --------------------------------------------------------------------------------------------
# 2. sts_core.systems.sts.dynamics.f vs θ̈ of the mechanics model
# --------------------------------------------------------------------------------------------


def test_dynamics_f_matches_mechanics(mech, points):
    _, ev = mech
    x, p, u = points
    xdot = dynamics.f(x, p, u)
    xdot2, *_ = dynamics.f_and_jacobians(x, p, u)
    assert xdot.shape == (N_POINTS, 6)
    np.testing.assert_array_equal(xdot[:, :3], x[:, 3:])
    errs = []
    for i in range(N_POINTS):
        dd = np.linalg.solve(ev("M_mech", x[i], p[i], u[i]), ev("forcing_mech", x[i], p[i], u[i]).ravel())
        errs.append(_rel(xdot[i, 3:], dd))
        # f_and_jacobians uses inv(M) @ b instead of solve: same value to rounding.
        assert _rel(xdot2[i], xdot[i]) < RTOL
    assert max(errs) < RTOL, max(errs)


# --------------------------------------------------------------------------------------------
# 3. Exact Jacobians vs central finite differences of f
# --------------------------------------------------------------------------------------------

FD_REL_STEP = 1e-6
# Central differences: truncation ~ h² |f'''| ≈ 1e-12 |f|, rounding ~ eps |f| / h ≈ 2e-10 |f|
# relative to the Jacobian's scale; 1e-6 leaves ample margin against both.
FD_RTOL = 1e-6


def _central_fd(func, z):
    """∂func/∂z by central differences, batched: z (n, k) → (n, 6, k)."""
    n, k = z.shape
    jac = np.empty((n, 6, k))
    for j in range(k):
        h = FD_REL_STEP * np.maximum(np.abs(z[:, j]), 1.0)
        zp, zm = z.copy(), z.copy()
        zp[:, j] += h
        zm[:, j] -= h
        jac[:, :, j] = (func(zp) - func(zm)) / (2 * h[:, None])
    return jac


def test_jacobians_match_finite_differences(points):
    x, p, u = (a[:6] for a in points)
    _, fx, fu, fp = dynamics.f_and_jacobians(x, p, u)
    fd = {
        "x": (fx, _central_fd(lambda z: dynamics.f(z, p, u), x)),
        "u": (fu, _central_fd(lambda z: dynamics.f(x, p, z), u)),
        "p": (fp, _central_fd(lambda z: dynamics.f(x, z, u), p)),
    }
    for name, (exact, approx) in fd.items():
        assert exact.shape == approx.shape, name
        for i in range(x.shape[0]):
            err = _rel(exact[i], approx[i])
            assert err < FD_RTOL, (name, i, err)


@pytest.mark.parametrize("name", ["dynamics_values", "dynamics", "com_values", "com_map"])
def test_printed_closed_forms_are_the_lambdified_model(name):
    """The NumPy closed forms that run (printed into _generated.py) against sympy's own lambdify of the
    same expressions, at 50 random points: every entry, structural zeros included."""
    from sts_core.symbolic import structural_entries
    from sts_core.systems.sts import closed_forms, codegen

    args, outputs, _ = codegen.closed_forms()[name]
    shapes, slots, flat = structural_entries(outputs)
    lam = sp.lambdify(args, flat, modules="numpy")
    columns = list(np.random.default_rng(7).uniform(0.2, 1.5, size=(len(args), 50)))
    got = getattr(closed_forms, f"compiled_{name}")()(*columns)
    assert {k: v.shape[1:] for k, v in got.items()} == shapes
    want = {k: np.zeros((50,) + shape) for k, shape in shapes.items()}
    for (out, idx), value in zip(slots, lam(*columns)):
        want[out][(slice(None),) + idx] = value
    for k in shapes:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-12, err_msg=k)
