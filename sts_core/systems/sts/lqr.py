"""Finite-horizon LQR along the reference: `eq:LTV`, `eq:Ric`, `eq:LQRgain`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ...lqr import DenseTable, check_weights as _check_weights, solve_riccati
from .kernels import riccati_rhs
from .reference import TabulatedReference


def check_weights(Q: np.ndarray, R: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q, S symmetric positive semi-definite (6×6) and R symmetric positive definite (4×4), else ValueError
    (:func:`sts_core.lqr.check_weights` at the STS system's sizes)."""
    return _check_weights(Q, R, S, 6, 4)


@dataclass(frozen=True, eq=False)
class LQRGain:
    """K_LQR(t) = R⁻¹ B2(t)ᵀ P(t) (`eq:LQRgain`), P from `eq:Ric` solved backwards from P(tf) = S.

    A(t), B2(t) come from the tabulated reference. P is the dense (continuous, 7th-order) interpolant of an
    explicit 8(5,3) Runge–Kutta solve (DOP853, :func:`sts_core.lqr.solve_riccati`, with the Riccati right-hand
    side compiled) at the given tolerances, so K is available at any t in [0, tf], including the terminal
    layer, where |K| rises from ~7e2 at t = 3.49 s to ~2e5 at tf.
    """

    reference: TabulatedReference
    Q: np.ndarray
    R: np.ndarray
    S: np.ndarray
    rtol: float = 1e-10
    atol: float = 1e-6

    def __post_init__(self) -> None:
        Q, R, S = check_weights(self.Q, self.R, self.S)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "S", S)
        R_inv = np.linalg.inv(R)
        tf = self.reference.tf
        table = self.reference.table

        def rhs(tau, y):  # τ = tf − t, so dP/dτ = −Ṗ; compiled: the NumPy form cost 0.35 s per process
            return riccati_rhs(tau, y, tf, table.x, table.c, Q, R_inv)

        solution = solve_riccati(rhs, S, 0.0, tf, R_inv, self.rtol, self.atol)
        object.__setattr__(self, "_table", solution.table)
        object.__setattr__(self, "_R_inv", R_inv)
        object.__setattr__(self, "n_rhs_", solution.n_rhs)

    @property
    def table(self) -> DenseTable:
        """The stacked dense output of P(τ), τ = tf − t (polynomial pieces), read-only."""
        return self._table

    @property
    def R_inv(self) -> np.ndarray:
        return self._R_inv

    def P(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return self._table(self.reference.tf - t.ravel()).reshape(t.shape + (6, 6))

    def gain(self, t: np.ndarray, B2: np.ndarray | None = None) -> np.ndarray:
        """K_LQR(t), shape (..., 4, 6); pass B2(t) when it is already at hand."""
        if B2 is None:
            B2 = self.reference(t)[3]
        return self._R_inv @ np.swapaxes(B2, -1, -2) @ self.P(t)


@dataclass(frozen=True, eq=False)
class TabulatedGain:
    """A feedback gain K(t) designed elsewhere, given on a time grid (for example the authors' TCST
    gain `KLQRSTS1`) and used in place of K_LQR in `eq:feedback controller`: linear in t between
    the grid times, constant beyond its ends. ``t`` (n,) strictly increasing, ``K`` (n, 4, 6)."""

    t: np.ndarray
    K: np.ndarray

    def __post_init__(self) -> None:
        t, K = check_gain_table(self.t, self.K)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "K", K)

    def gain(self, t: np.ndarray, B2: np.ndarray | None = None) -> np.ndarray:
        """K(t), shape (..., 4, 6); ``B2`` is accepted for the interface of :class:`LQRGain` and unused."""
        t = np.asarray(t, dtype=float)
        flat = np.clip(t.ravel(), self.t[0], self.t[-1])
        k = np.clip(np.searchsorted(self.t, flat, side="right") - 1, 0, len(self.t) - 2)
        w = ((flat - self.t[k]) / (self.t[k + 1] - self.t[k]))[:, None, None]
        return ((1 - w) * self.K[k] + w * self.K[k + 1]).reshape(t.shape + (4, 6))


def check_gain_table(t, K, tf: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A tabulated gain's grid and values as float arrays, else ValueError naming ``t`` or ``K``."""
    try:
        t, K = np.asarray(t, dtype=float), np.asarray(K, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"gain: the table is not numeric ({exc})") from None
    if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0) or not np.all(np.isfinite(t)):
        raise ValueError(f"gain.t: expected at least 2 strictly increasing finite times, got shape {t.shape}")
    if K.shape != (len(t), 4, 6):
        raise ValueError(f"gain.K: expected shape ({len(t)}, 4, 6) (time, input, state), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("gain.K: entries must be finite")
    if tf is not None and (t[0] > 1e-9 or t[-1] < tf - 1e-9):
        raise ValueError(f"gain.t: the table covers [{t[0]:g}, {t[-1]:g}] s, not the horizon [0, {tf:g}] s")
    return t, K
