"""The STS closed loop in interval arithmetic (`eq:Nonlinear` over a box of states, parameters and
times), for the sound bound of :mod:`sts_core.guaranteed`: generated from the sympy model, with the
reference and the Riccati solution enclosed through their own polynomial pieces."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import sympy as sp

from ...guaranteed import Interval, IntervalFunction, iv_concat, iv_matmul, iv_solve

@lru_cache(maxsize=None)
def interval_dynamics() -> tuple[IntervalFunction, IntervalFunction]:
    """Interval twins of :func:`sts_core.systems.sts.closed_forms.compiled_dynamics_values` and
    :func:`sts_core.systems.sts.closed_forms.compiled_dynamics`, built from the same sympy expressions: (M, A, b = A_τu − F)
    and the Jacobians of r = A_τu − F − M a in x and p."""
    from .model import force_vector, input_matrix, mass_matrix, symbols

    s = symbols()
    M = mass_matrix(s.theta, s.p)
    A = input_matrix(s.theta, s.p)
    F = force_vector(s.theta, s.dtheta, s.p)
    b = A * sp.Matrix(s.u) - F
    r = b - M * sp.Matrix(s.ddtheta)
    x = sp.Matrix(s.theta + s.dtheta)
    values = IntervalFunction([*s.theta, *s.dtheta, *s.p, *s.u], {"M": M, "A": A, "b": b})
    jac = IntervalFunction([*s.theta, *s.dtheta, *s.p, *s.u, *s.ddtheta],
                           {"dr_dx": r.jacobian(x), "dr_dp": r.jacobian(sp.Matrix(s.p))})
    return values, jac


# --------------------------------------------------------------------------------------------
# What the guaranteed integrator needs of a system
# --------------------------------------------------------------------------------------------

def _ppoly_enclosure(breaks: np.ndarray, coeffs: np.ndarray, t_lo: float, t_hi: float) -> Interval:
    """Enclosure of a scipy PPoly (local power basis, c (k, m, ...), extrapolating) over [t_lo, t_hi]."""
    m = coeffs.shape[1]
    i0 = int(np.clip(np.searchsorted(breaks, t_lo, side="right") - 1, 0, m - 1))
    i1 = int(np.clip(np.searchsorted(breaks, t_hi, side="right") - 1, 0, m - 1))
    out = None
    for i in range(i0, i1 + 1):
        a = t_lo if i == i0 else breaks[i]
        b = t_hi if i == i1 else breaks[i + 1]
        s = Interval(np.asarray(a)) - breaks[i]
        s = s.hull(Interval(np.asarray(b)) - breaks[i])
        v = Interval(coeffs[0, i])
        for j in range(1, coeffs.shape[0]):
            v = v * s + coeffs[j, i]
        out = v if out is None else out.hull(v)
    return out


class STSIntervalClosedLoop:
    """Interval enclosures of the STS closed loop f_cl(t, x, p) = f(x, p, û(t) − K_LQR(t)(x − x̂(t)))
    (`eq:Nonlinear`) and of its Jacobians, from the sympy model and the polynomial tables of the
    reference and of the Riccati solution of an :class:`~sts_core.systems.sts.closed_loop.STSClosedLoop`."""

    n_x, n_p = 6, 12

    def __init__(self, loop) -> None:
        self.loop = loop
        table = loop.reference.table  # PPoly of [x̂, û, A, B2] (sts_core.systems.sts.reference.TabulatedReference)
        self._ref_breaks, self._ref_c = np.asarray(table.x), np.asarray(table.c)
        dense = loop.gain.table  # DOP853 dense output of P(τ), τ = tf − t (sts_core.lqr.DenseTable)
        self._P = dense
        self._R_inv = np.asarray(loop.gain.R_inv)
        self._tf = float(loop.reference.tf)
        self._values, self._jac = interval_dynamics()

    @property
    def x0(self) -> np.ndarray:
        return self.loop.x0

    def _riccati(self, t: Interval) -> Interval:
        """P over the time interval t (the dense polynomials of the backward DOP853 solve)."""
        tau = Interval(self._tf) - t
        d = self._P
        j0 = int(np.clip(np.searchsorted(d.ts, tau.lo, side="left") - 1, 0, len(d.h) - 1))
        j1 = int(np.clip(np.searchsorted(d.ts, tau.hi, side="left") - 1, 0, len(d.h) - 1))
        out = None
        for j in range(j0, j1 + 1):
            lo = float(tau.lo) if j == j0 else d.ts[j]
            hi = float(tau.hi) if j == j1 else d.ts[j + 1]
            s = (Interval(np.asarray(lo), np.asarray(hi)) - d.t_old[j]) / Interval(d.h[j])
            one_minus = 1.0 - s
            y = Interval(np.zeros(d.y_old.shape[1]))
            for i, F in enumerate(d.F_reversed[:, j]):
                y = y + F
                y = y * (s if i % 2 == 0 else one_minus)
            y = y + d.y_old[j]
            out = y if out is None else out.hull(y)
        return out.reshape(6, 6)

    def interval_schedule(self, t: Interval) -> tuple[Interval, Interval, Interval]:
        """x̂, û and K_LQR = R⁻¹B2ᵀP (`eq:LQRgain`) enclosed over the time interval t."""
        v = _ppoly_enclosure(self._ref_breaks, self._ref_c, float(t.lo), float(t.hi))
        x_hat, u_hat, B2 = v[0:6], v[6:10], v[46:70].reshape(6, 4)
        K = iv_matmul(self._R_inv, iv_matmul(B2.T, self._riccati(t)))
        return x_hat, u_hat, K

    def _accel(self, t, x, p):
        x_hat, u_hat, K = self.interval_schedule(t)
        u = u_hat - iv_matmul(K, x - x_hat)
        cols = [x[i] for i in range(6)] + [p[i] for i in range(12)] + [u[i] for i in range(4)]
        vals = self._values(*cols)
        a = iv_solve(vals["M"], vals["b"])
        return a, u, K, vals, cols

    def interval_rhs(self, t: Interval, x: Interval, p: Interval) -> Interval:
        a, *_ = self._accel(t, x, p)
        return iv_concat([x[3:6], a], axis=0)

    def interval_rhs_and_jacobians(self, t: Interval, x: Interval, p: Interval):
        """f_cl, ∂f_cl/∂x = ∂f/∂x − ∂f/∂u K_LQR and ∂f_cl/∂p = ∂f/∂p (implicit-function form
        ∂θ̈/∂q = M⁻¹ ∂r/∂q, ∂θ̈/∂u = M⁻¹A_τ, as :func:`sts_core.systems.sts.dynamics.f_and_jacobians`)."""
        a, u, K, vals, cols = self._accel(t, x, p)
        jac = self._jac(*cols, a[0], a[1], a[2])
        # ∂θ̈/∂x − ∂θ̈/∂u K = M⁻¹(∂r/∂x − A_τ K): one solve, so that the two terms share M⁻¹
        rhs = iv_concat([jac["dr_dx"] - iv_matmul(vals["A"], K), jac["dr_dp"]], axis=1)  # (3, 6 + 12)
        sol = iv_solve(vals["M"], rhs)
        lower, ddp = sol[:, 0:6], sol[:, 6:18]
        upper = Interval(np.hstack([np.zeros((3, 3)), np.eye(3)]))
        jx = iv_concat([upper, lower], axis=0)
        jp = iv_concat([Interval(np.zeros((3, 12))), ddp], axis=0)
        return iv_concat([x[3:6], a], axis=0), jx, jp


# --------------------------------------------------------------------------------------------
# The guaranteed integrator
# --------------------------------------------------------------------------------------------

