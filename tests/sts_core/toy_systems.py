"""Small parametric systems with known solutions, for testing the reachability engine.

Both follow :class:`sts_core.system.ParametricSystem`; ``schedule(t)`` hands the time itself to the
right-hand side (``sched[0]``), since these systems have no reference or gain schedule.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy.linalg import expm


@pytest.fixture(scope="module")
def serial_numba():
    """One numba thread while integrating small batches: the integrator's parallel (OpenMP) kernels
    cost more in thread hand-offs than they compute for a few samples, and on a shared 2-core machine
    their spin-waiting made single calls 10–400x slower (0.25 s → up to 95 s for one STS sample)."""
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(n)


class AffineSystem:
    """ẋ = A x + B p, x(0) = x0, A Hurwitz: x(t) = e^{At} x0 + A⁻¹(e^{At} − I) B p is affine in p and
    S(t) = A⁻¹(e^{At} − I) B does not depend on p, so the interval hull of the reachable set at t is
    attained at box corners and Proposition 1 is tight (every d = 0)."""

    A = np.array([[-0.5, 2.0], [-2.0, -0.5]])
    B = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.3]])
    x0 = np.array([1.0, 0.0])
    n_x, n_p = 2, 3
    lower = np.array([0.5, -1.0, 2.0])
    upper = np.array([1.5, 1.0, 3.0])

    def schedule(self, t):
        return (np.asarray(t, dtype=float),)

    def rhs(self, sched, x, p):
        return x @ self.A.T + p @ self.B.T

    def rhs_and_jacobians(self, sched, x, p):
        n = len(x)
        return (self.rhs(sched, x, p), np.broadcast_to(self.A, (n, 2, 2)), np.broadcast_to(self.B, (n, 2, 3)))

    def exact(self, t: np.ndarray, p: np.ndarray) -> np.ndarray:
        """x(t; p) for t (T,), p (k, n_p) → (k, T, n_x)."""
        out = []
        A_inv = np.linalg.inv(self.A)
        for ti in np.asarray(t, dtype=float):
            E = expm(self.A * ti)
            out.append(E @ self.x0 + (A_inv @ (E - np.eye(2)) @ self.B @ np.atleast_2d(p).T).T)
        return np.stack(out, axis=1)

    def corners(self) -> np.ndarray:
        bits = (np.arange(2**self.n_p)[:, None] >> np.arange(self.n_p)) & 1
        return np.where(bits == 1, self.upper, self.lower)


def _cos_range(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact range of cos over the angle intervals [a, b] (elementwise, a ≤ b)."""
    lo = np.minimum(np.cos(a), np.cos(b))
    hi = np.maximum(np.cos(a), np.cos(b))
    # cos = +1 at 2kπ, −1 at (2k+1)π: is such a point inside [a, b]?
    has_max = np.floor(b / (2 * np.pi)) * 2 * np.pi >= a
    has_min = np.floor((b - np.pi) / (2 * np.pi)) * 2 * np.pi + np.pi >= a
    return np.where(has_min, -1.0, lo), np.where(has_max, 1.0, hi)


class SineSystem:
    """ẋ1 = p1 p2 cos(p1 t), ẋ2 = p1 p2 cos(p2 t), x(0) = 0: x = [p2 sin(p1 t), p1 sin(p2 t)].

    Non-monotone in p, with sensitivities S = [[p2 t cos(p1 t), sin(p1 t)], [sin(p2 t), p1 t cos(p2 t)]]
    that change sign inside the box; their exact bounds over the box are known in closed form
    (:meth:`exact_sensitivity_bounds`), so Proposition 1 is a guaranteed over-approximation.
    """

    x0 = np.zeros(2)
    n_x, n_p = 2, 2
    lower = np.array([1.0, 0.5])
    upper = np.array([2.0, 1.5])

    def schedule(self, t):
        return (np.asarray(t, dtype=float),)

    def rhs(self, sched, x, p):
        t = sched[0]
        p1, p2 = p[:, 0], p[:, 1]
        return np.stack([p1 * p2 * np.cos(p1 * t), p1 * p2 * np.cos(p2 * t)], axis=1)

    def rhs_and_jacobians(self, sched, x, p):
        t = sched[0]
        p1, p2 = p[:, 0], p[:, 1]
        c1, s1, c2, s2 = np.cos(p1 * t), np.sin(p1 * t), np.cos(p2 * t), np.sin(p2 * t)
        jp = np.empty((len(p), 2, 2))
        jp[:, 0, 0] = p2 * c1 - p1 * p2 * t * s1
        jp[:, 0, 1] = p1 * c1
        jp[:, 1, 0] = p2 * c2
        jp[:, 1, 1] = p1 * c2 - p1 * p2 * t * s2
        return self.rhs(sched, x, p), np.zeros((len(p), 2, 2)), jp

    @staticmethod
    def exact(t: np.ndarray, p: np.ndarray) -> np.ndarray:
        """x(t; p): t (T,), p (k, 2) → (k, T, 2)."""
        t = np.asarray(t, dtype=float)[None, :]
        p = np.atleast_2d(p)
        p1, p2 = p[:, :1], p[:, 1:]
        return np.stack([p2 * np.sin(p1 * t), p1 * np.sin(p2 * t)], axis=-1)

    @staticmethod
    def exact_sensitivity(t: np.ndarray, p: np.ndarray) -> np.ndarray:
        """S(t; p): (k, T, 2, 2)."""
        t = np.asarray(t, dtype=float)[None, :]
        p = np.atleast_2d(p)
        p1, p2 = p[:, :1], p[:, 1:]
        S = np.empty((len(p), t.shape[1], 2, 2))
        S[..., 0, 0] = p2 * t * np.cos(p1 * t)
        S[..., 0, 1] = np.sin(p1 * t)
        S[..., 1, 0] = np.sin(p2 * t)
        S[..., 1, 1] = p1 * t * np.cos(p2 * t)
        return S

    def exact_sensitivity_bounds(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """min/max of S(t; p) over the whole box, (T, 2, 2) each, in closed form."""
        t = np.asarray(t, dtype=float)
        (a1, a2), (b1, b2) = self.lower, self.upper  # p1 ∈ [a1, b1], p2 ∈ [a2, b2]
        L, U = np.empty((t.size, 2, 2)), np.empty((t.size, 2, 2))
        for (i, j), (c_lo, c_hi), (q_lo, q_hi), cosine in (
            ((0, 0), (a1, b1), (a2, b2), True), ((0, 1), (a1, b1), (0, 0), False),
            ((1, 0), (a2, b2), (0, 0), False), ((1, 1), (a2, b2), (a1, b1), True),
        ):
            if cosine:  # q t cos(c t) with q ∈ [q_lo, q_hi] > 0, c ∈ [c_lo, c_hi]
                lo, hi = _cos_range(c_lo * t, c_hi * t)
                L[:, i, j] = t * np.minimum(q_lo * lo, q_hi * lo)
                U[:, i, j] = t * np.maximum(q_lo * hi, q_hi * hi)
            else:  # sin(c t) = cos(c t − π/2)
                lo, hi = _cos_range(c_lo * t - np.pi / 2, c_hi * t - np.pi / 2)
                L[:, i, j], U[:, i, j] = lo, hi
        return L, U
