"""The finite-horizon LQR along a nominal motion, for any system: the linearisation ẋ = A(t) x + B(t) u
(`eq:LTV`), the Riccati differential equation solved backwards from P(tf) = S (`eq:Ric`),

    −Ṗ = AᵀP + PA − P B R⁻¹ Bᵀ P + Q,

and the gain K(t) = R⁻¹ B(t)ᵀ P(t) (`eq:LQRgain`). One solver serves the STS plug-in (its Riccati
right-hand side compiled, :mod:`sts_core.systems.sts.lqr`) and every model file that asks for the LQR
(:mod:`sts_core.modelling`): SciPy's DOP853 in τ = tf − t with its dense output, so that P, and K, are
available at any t of the horizon, the terminal layer included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp


def check_weights(Q, R, S, n_x: int, n_u: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q, S symmetric positive semi-definite (n_x × n_x) and R symmetric positive definite (n_u × n_u), each given
    as a matrix or its diagonal; else ValueError naming the weight."""
    out = []
    for name, W, n, strict in (("Q", Q, n_x, False), ("R", R, n_u, True), ("S", S, n_x, False)):
        try:
            W = np.asarray(W, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: not a numeric matrix ({exc})") from None
        if W.ndim == 1:
            W = np.diag(W)
        if W.shape != (n, n):
            raise ValueError(f"{name}: expected a {n}x{n} matrix or {n} diagonal entries, got shape {W.shape}")
        if not np.all(np.isfinite(W)):
            raise ValueError(f"{name}: entries must be finite")
        if not np.allclose(W, W.T, rtol=1e-12, atol=0):
            raise ValueError(f"{name}: must be symmetric")
        lam = np.linalg.eigvalsh(W).min()
        if (strict and lam <= 0) or (not strict and lam < -1e-12 * max(1.0, np.abs(W).max())):
            kind = "positive definite" if strict else "positive semi-definite"
            raise ValueError(f"{name}: must be {kind} (smallest eigenvalue {lam:.3g})")
        out.append(W)
    return tuple(out)


class DenseTable:
    """SciPy's DOP853 dense output (an ``OdeSolution``) as stacked arrays, evaluated in one pass.

    The same 7th-degree polynomials in the same operation order as
    ``scipy.integrate._ivp.rk.Dop853DenseOutput``, without its Python loop over segments (it cost
    ~0.1 ms per call, a fifth of a 50-sample integration step).
    """

    def __init__(self, solution) -> None:
        parts = solution.interpolants
        self.ts = np.asarray(solution.ts, dtype=float)
        self.t_old = np.array([d.t_old for d in parts])
        self.h = np.array([d.h for d in parts])
        self.F_reversed = np.stack([d.F[::-1] for d in parts], axis=1)  # (7, m, n_y)
        self.y_old = np.stack([d.y_old for d in parts])

    def __call__(self, t: np.ndarray, seg: np.ndarray | None = None) -> np.ndarray:
        """Values at t (n,), shape (n, n_y); a time on a step boundary takes the earlier step (as scipy), unless
        ``seg`` (n,) names the step whose polynomial to evaluate (a one-sided value at its end)."""
        if seg is None:
            seg = np.clip(np.searchsorted(self.ts, t, side="left") - 1, 0, len(self.h) - 1)
        x = ((t - self.t_old[seg]) / self.h[seg])[:, None]
        y = np.zeros((len(t), self.y_old.shape[1]))
        for i, F in enumerate(self.F_reversed[:, seg]):
            y += F
            y *= x if i % 2 == 0 else 1 - x
        return y + self.y_old[seg]

    def derivative(self, t: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """d/dt of the polynomial of step ``seg`` at t (n,), (n, n_y): the interpolant's own derivative (which differs
        from the equation's right-hand side by the interpolation error)."""
        x = ((t - self.t_old[seg]) / self.h[seg])[:, None]
        y = np.zeros((len(t), self.y_old.shape[1]))
        dy = np.zeros_like(y)
        for i, F in enumerate(self.F_reversed[:, seg]):
            y += F
            w, dw = (x, 1.0) if i % 2 == 0 else (1 - x, -1.0)
            dy = dy * w + y * dw
            y *= w
        return dy / self.h[seg][:, None]


class _Diverged(ArithmeticError):
    pass


@dataclass(frozen=True, eq=False)
class RiccatiSolution:
    """P(t) of `eq:Ric` on [t0, tf] (dense, continuous), K(t) = R⁻¹ B(t)ᵀ P(t); ``n_rhs`` its right-hand sides."""

    tf: float
    n_x: int
    table: Callable[[np.ndarray], np.ndarray]  # vec(P) at τ = tf − t, (n, n_x²): a DenseTable for DOP853
    R_inv: np.ndarray
    n_rhs: int

    def P(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.asarray(self.table(self.tf - t.ravel())).reshape(t.shape + (self.n_x, self.n_x))

    def gain(self, t: np.ndarray, B: np.ndarray) -> np.ndarray:
        """K(t) (..., n_u, n_x) from B(t) (..., n_x, n_u) (`eq:LQRgain`)."""
        return self.R_inv @ np.swapaxes(B, -1, -2) @ self.P(t)


def riccati_rhs(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R_inv: np.ndarray, P: np.ndarray) -> np.ndarray:
    """dP/dτ = AᵀP + PA − P B R⁻¹ Bᵀ P + Q at one time (τ = tf − t: −Ṗ of `eq:Ric`)."""
    PB = P @ B
    return A.T @ P + P @ A - PB @ R_inv @ PB.T + Q


def riccati_jacobian(A: np.ndarray, B: np.ndarray, R_inv: np.ndarray, P: np.ndarray) -> np.ndarray:
    """∂vec(dP/dτ)/∂vec(P), vec row-major (vec(M X N) = (M ⊗ Nᵀ) vec(X)): Aᵀ⊗I + I⊗Aᵀ − PG⊗I − I⊗PG, G = B R⁻¹ Bᵀ."""
    I, PG = np.eye(len(A)), P @ B @ R_inv @ B.T
    return np.kron(A.T, I) + np.kron(I, A.T) - np.kron(PG, I) - np.kron(I, PG)


def solve_riccati(rhs: Callable[[float, np.ndarray], np.ndarray], S: np.ndarray, t0: float, tf: float,
                  R_inv: np.ndarray, rtol: float = 1e-10, atol: float = 1e-6, method: str = "DOP853",
                  jac: Callable | None = None) -> RiccatiSolution:
    """`eq:Ric` backwards from P(tf) = S to t0: ``rhs(τ, vec(P))`` → vec(dP/dτ), τ = tf − t (see
    :func:`riccati_rhs`), by SciPy's ``method`` (DOP853: explicit; Radau: for a stiff terminal layer) with dense
    output (``jac``: the Jacobian of ``rhs``, for an implicit method); RuntimeError naming the time where it
    diverges."""
    n = len(S)

    def guarded(tau, y):
        dP = rhs(tau, y)
        if not np.isfinite(dP).all():  # solve_ivp would go on with t = NaN for ever (S = 1e200 did)
            raise _Diverged(f"dP/dtau is not finite at t = {tf - tau:g} s")
        return dP

    try:
        sol = solve_ivp(guarded, (0.0, tf - t0), np.asarray(S, dtype=float).ravel(), method=method, rtol=rtol,
                        atol=atol, dense_output=True, **({"jac": jac} if jac is not None else {}))
    except _Diverged as exc:
        raise RuntimeError(f"Riccati equation (eq:Ric) failed: {exc}") from None
    if not sol.success:
        raise RuntimeError(f"Riccati equation (eq:Ric) failed: {sol.message}")
    table = DenseTable(sol.sol) if method == "DOP853" else (lambda tau: sol.sol(tau).T)
    return RiccatiSolution(tf, n, table, R_inv, sol.nfev)


def finite_horizon_lqr(linearisation: Callable[[float], tuple[np.ndarray, np.ndarray]], Q, R, S, t0: float,
                       tf: float, rtol: float = 1e-10, atol: float = 1e-6) -> RiccatiSolution:
    """The LQR of the linear time-varying system ``linearisation(t)`` → (A(t), B(t)) on [t0, tf], weights Q, R, S
    (matrices or diagonals, :func:`check_weights`), in NumPy; P and K on [t0, tf].

    Two things make the equation hard for a general system. A large terminal weight makes it stiff in its
    terminal layer (P falls from S within ~R/(S|B|²), and an explicit method that overshoots below 0 diverges):
    it is solved by Radau, an implicit method, with the exact Jacobian (:func:`riccati_jacobian`). And P's
    antisymmetric part, zero in exact arithmetic, grows from round-off as e^{2λτ} with the unstable
    eigenvalues λ of A (a chain of links held up against gravity): the right-hand side is taken at
    (P + Pᵀ)/2, so that it stays zero."""
    A0, B0 = linearisation(tf)
    Q, R, S = check_weights(Q, R, S, *np.shape(B0))
    R_inv = np.linalg.inv(R)
    n = len(A0)
    swap = np.eye(n * n)[np.arange(n * n).reshape(n, n).T.ravel()]  # vec(Pᵀ) = swap @ vec(P)
    symmetric = 0.5 * (np.eye(n * n) + swap)

    def rhs(tau, y):
        A, B = linearisation(tf - tau)
        P = y.reshape(n, n)
        return riccati_rhs(A, B, Q, R_inv, 0.5 * (P + P.T)).ravel()

    def jac(tau, y):
        A, B = linearisation(tf - tau)
        P = y.reshape(n, n)
        return riccati_jacobian(A, B, R_inv, 0.5 * (P + P.T)) @ symmetric

    return solve_riccati(rhs, S, t0, tf, R_inv, rtol, atol, method="Radau", jac=jac)
