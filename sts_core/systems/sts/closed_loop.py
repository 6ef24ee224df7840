"""The STS closed loop f_cl(t,x,p) = f(x, p, û(t) − K_LQR(t)(x − x̂(t))) (`eq:Nonlinear`) and the
feedback law K(t,x,p) = û(t) − K_LQR(t)(x − x̂(t)) (`eq:feedback controller`).

The schedule [x̂, û, K] the integrator reads is a cubic Hermite table (:mod:`sts_core.hermite`) of the exact
one (the reference's quintic table, the Riccati equation's dense solution, or the tabulated gain): nodes at
every knot of the reference, at every step of the Riccati solution (each cut in eight, for its terminal layer)
and at every time of a tabulated gain, so that each piece is smooth; within 1e-11 of the exact K relative to
its size (tested). Each sample takes its own steps, so the schedule is evaluated at every stage of every
sample: exact, it cost more than the closed loop itself."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ...hermite import HermiteTable, coefficients
from . import kernels
from .dynamics import f, f_and_jacobians
from .lqr import LQRGain, TabulatedGain
from .reference import TabulatedReference


@dataclass(frozen=True, eq=False)
class STSClosedLoop:
    """The three-link model under the finite-horizon LQR; a :class:`~sts_core.system.ParametricSystem`."""

    reference: TabulatedReference
    gain: LQRGain | TabulatedGain
    n_x: int = 6
    n_p: int = 12

    @property
    def x0(self) -> np.ndarray:
        return self.reference(0.0)[0]

    def schedule(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x̂(t), û(t), K_LQR(t) at an array of times, from the table the integrator reads (:meth:`stage_schedule`)."""
        t = np.asarray(t, dtype=float)
        rows = self.stage_schedule(t.ravel())
        return (rows[:, :6].reshape(t.shape + (6,)), rows[:, 6:10].reshape(t.shape + (4,)),
                rows[:, 10:].reshape(t.shape + (4, 6)))

    def exact_schedule(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x̂(t), û(t), K_LQR(t) evaluated exactly (the reference's table and the Riccati solution, or the
        tabulated gain): what the table interpolates, and the independent path reads."""
        x_hat, u_hat, _, B2 = self.reference(t)
        return x_hat, u_hat, self.gain.gain(t, B2)

    @staticmethod
    def feedback(sched, x: np.ndarray) -> np.ndarray:
        """u = û − K_LQR (x − x̂) (`eq:feedback controller`); x (..., 6), sched with matching time axes."""
        x_hat, u_hat, K = sched
        return u_hat - np.einsum("...ij,...j->...i", K, x - x_hat)

    @cached_property
    def table(self) -> HermiteTable:
        """The schedule's Hermite table (:func:`schedule_table`), built once."""
        return schedule_table(self.reference, self.gain)

    def stage_schedule(self, t: np.ndarray) -> np.ndarray:
        """The rows [x̂ (6), û (4), K (4×6)] at the times t, (n, 34), compiled: what the compiled step's
        callbacks read."""
        return self.table.rows(t)

    @cached_property
    def _packed_table(self) -> np.ndarray:
        inner = self.table.packed()
        return np.concatenate([[1.0 + inner.size], inner])

    @property
    def compiled_schedule(self):
        """:meth:`stage_schedule` as a C callback with its packed table (:data:`sts_core.sensitivity.SCHEDULE`):
        the whole integration then runs compiled."""
        return kernels.callback("schedule"), self._packed_table, 34

    @property
    def compiled_stages(self) -> "_Callbacks":
        """The batch right-hand sides f_cl and [f_cl; vec(Ṡ)] as C callbacks of the compiled step
        (:data:`sts_core.sensitivity.STAGE_RHS`), each compiled when first taken."""
        return _Callbacks(("rhs", "sensitivity_rhs"))

    def rhs(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """f_cl(t, x, p) for a batch (compiled kernel; :meth:`rhs_reference` is the NumPy twin), at one time's
        schedule or at one per row (each sample at its own time)."""
        return _per_row(kernels.closed_loop_rhs, sched, x, p)

    def sensitivity_rhs(self, sched, Y: np.ndarray, p: np.ndarray) -> np.ndarray:
        """[f_cl; vec(Ṡ)] for Y = [x, vec(S)] of shape (n, 78) (`eq:sensitivity system`, compiled)."""
        return _per_row(kernels.closed_loop_sensitivity_rhs, sched, Y, p)

    def rhs_reference(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return f(x, p, self.feedback(sched, x))

    def rhs_and_jacobians(self, sched, x: np.ndarray, p: np.ndarray):
        """f_cl, ∂f_cl/∂x = ∂f/∂x − ∂f/∂u K_LQR, ∂f_cl/∂p = ∂f/∂p (the Jacobians of `eq:sensitivity system`)."""
        value, fx, fu, fp = f_and_jacobians(x, p, self.feedback(sched, x))
        return value, fx - fu @ sched[2], fp

    def input_sensitivity(self, sched, S_x: np.ndarray) -> np.ndarray:
        """S^u = −K_LQR S^x (`eq:sensitivity u reduced`), with K_LQR from ``sched``."""
        return input_sensitivity(sched[2], S_x)


def _per_row(kernel, sched, Y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``kernel`` on a batch at one schedule, or row by row at a schedule per row (x̂ (n, 6): the samples' own times)."""
    out = np.empty_like(Y)
    if np.ndim(sched[0]) == 1:
        kernel(Y, p, *sched, out)
    else:
        for i in range(len(Y)):
            kernel(Y[i:i + 1], p[i:i + 1], *(s[i] for s in sched), out[i:i + 1])
    return out


class _Callbacks:
    """A pair of :func:`kernels.callback` names, indexed like the pair of callbacks they name."""

    def __init__(self, names: tuple[str, str]):
        self.names = names

    def __getitem__(self, k: int):
        return kernels.callback(self.names[k])

    def __len__(self) -> int:
        return len(self.names)


def input_sensitivity(K_lqr: np.ndarray, S_x: np.ndarray) -> np.ndarray:
    """S^u = −K_LQR(t) S^x(t) (`eq:sensitivity u reduced`): K_LQR (T, 4, 6), S_x (..., T, 6, n_p)."""
    return -K_lqr @ S_x


def _piece(c: np.ndarray, x: np.ndarray, seg: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and t-derivatives (n, ncol) of a PPoly's pieces ``seg`` (c (k, m, ncol), breakpoints x) at t (n,)."""
    dx = (t - x[seg])[:, None]
    k = c.shape[0]
    v, dv = np.zeros((len(t), c.shape[2])), np.zeros((len(t), c.shape[2]))
    for j in range(k):
        coef = c[j, seg]
        v = v * dx + coef
        if j < k - 1:
            dv = dv * dx + (k - 1 - j) * coef
    return v, dv


def schedule_table(reference: TabulatedReference, gain: LQRGain | TabulatedGain) -> HermiteTable:
    """The cubic Hermite table of [x̂, û, K] (see the module docstring): on each interval the values and the
    derivatives at its ends from the smooth piece it lies in (the reference's, the Riccati step's, the
    tabulated gain's), dK/dt = R⁻¹(dB2ᵀ/dt P + B2ᵀ dP/dt) with dP/dt the Riccati solution's dense interpolant's."""
    tf = reference.tf
    table = reference.table
    x, c = np.asarray(table.x), np.asarray(table.c)
    parts = [x]
    if isinstance(gain, TabulatedGain):
        parts.append(np.clip(gain.t, 0.0, tf))
    else:
        d = gain.table
        steps = tf - d.ts
        parts.append(np.concatenate([np.linspace(a, b, 9) for a, b in zip(steps[:-1], steps[1:])]))
    parts.append(0.5 * (x[:-1] + x[1:]))  # the reference's knots halved: its quintic pieces within 1e-11
    nodes = np.unique(np.clip(np.concatenate(parts), 0.0, tf))
    nodes = nodes[np.concatenate([[True], np.diff(nodes) > 1e-12 * tf])]
    a, b = nodes[:-1], nodes[1:]
    mid = 0.5 * (a + b)
    seg = np.clip(np.searchsorted(x, mid, side="right") - 1, 0, c.shape[1] - 1)
    ends = {}
    for name, t in (("a", a), ("b", b)):
        v, dv = _piece(c, x, seg, t)
        B2, dB2 = v[:, 46:70].reshape(-1, 6, 4), dv[:, 46:70].reshape(-1, 6, 4)
        if isinstance(gain, TabulatedGain):
            g = np.clip(np.searchsorted(gain.t, mid, side="right") - 1, 0, len(gain.t) - 2)
            slope = (gain.K[g + 1] - gain.K[g]) / (gain.t[g + 1] - gain.t[g])[:, None, None]
            inside = (mid > gain.t[0]) & (mid < gain.t[-1])
            K = gain.gain(t)
            dK = np.where(inside[:, None, None], slope, 0.0)
        else:
            d = gain.table
            tau = tf - t
            dseg = np.clip(np.searchsorted(d.ts, tf - mid, side="left") - 1, 0, len(d.h) - 1)
            P = d(tau, dseg).reshape(-1, 6, 6)
            dP = -d.derivative(tau, dseg).reshape(-1, 6, 6)  # the interpolant's own: the table follows it
            K = gain.R_inv @ np.swapaxes(B2, 1, 2) @ P
            dK = gain.R_inv @ (np.swapaxes(dB2, 1, 2) @ P + np.swapaxes(B2, 1, 2) @ dP)
        ends[name] = (np.concatenate([v[:, :10], K.reshape(-1, 24)], axis=1),
                      np.concatenate([dv[:, :10], dK.reshape(-1, 24)], axis=1))
    return HermiteTable(nodes, coefficients(b - a, ends["a"][0], ends["b"][0], ends["a"][1], ends["b"][1]))
