"""The STS closed loop f_cl(t,x,p) = f(x, p, û(t) − K_LQR(t)(x − x̂(t))) (`eq:Nonlinear`) and the
feedback law K(t,x,p) = û(t) − K_LQR(t)(x − x̂(t)) (`eq:feedback controller`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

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
        """x̂(t), û(t), K_LQR(t) at an array of times."""
        x_hat, u_hat, _, B2 = self.reference(t)
        return x_hat, u_hat, self.gain.gain(t, B2)

    @staticmethod
    def feedback(sched, x: np.ndarray) -> np.ndarray:
        """u = û − K_LQR (x − x̂) (`eq:feedback controller`); x (..., 6), sched with matching time axes."""
        x_hat, u_hat, K = sched
        return u_hat - np.einsum("...ij,...j->...i", K, x - x_hat)

    @cached_property
    def _tables(self) -> tuple:
        table = self.reference.table
        x, c = np.ascontiguousarray(table.x), np.ascontiguousarray(table.c)
        if isinstance(self.gain, TabulatedGain):
            return kernels.tabulated_schedule_rows, (x, c, self.gain.t, np.ascontiguousarray(self.gain.K))
        d = self.gain.table
        return kernels.lqr_schedule_rows, (x, c, d.ts, d.t_old, d.h, np.ascontiguousarray(d.F_reversed),
                                           np.ascontiguousarray(d.y_old), np.ascontiguousarray(self.gain.R_inv),
                                           float(self.reference.tf))

    def stage_schedule(self, t: np.ndarray) -> np.ndarray:
        """The rows [x̂ (6), û (4), K (4×6)] at the times t, (n, 34), compiled: what the compiled step's
        callbacks read (:meth:`schedule` computes the same with NumPy, to round-off)."""
        fn, args = self._tables
        return fn(np.ascontiguousarray(t, dtype=float), *args)

    @cached_property
    def _packed_tables(self) -> tuple[str, np.ndarray]:
        fn, args = self._tables
        if fn is kernels.tabulated_schedule_rows:
            return "tabulated_schedule", kernels.pack_tabulated_schedule(*args)
        return "lqr_schedule", kernels.pack_lqr_schedule(*args)

    @property
    def compiled_schedule(self):
        """:meth:`stage_schedule` as a C callback with its packed tables (:data:`sts_core.sensitivity.SCHEDULE`):
        the whole integration then runs compiled."""
        name, data = self._packed_tables
        return kernels.callback(name), data, 34

    @property
    def compiled_stages(self) -> "_Callbacks":
        """The batch right-hand sides f_cl and [f_cl; vec(Ṡ)] as C callbacks of the compiled step
        (:data:`sts_core.sensitivity.STAGE_RHS`), each compiled when first taken."""
        return _Callbacks(("rhs", "sensitivity_rhs"))

    def rhs(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """f_cl(t, x, p) for a batch (compiled kernel; :meth:`rhs_reference` is the NumPy twin)."""
        out = np.empty_like(x)
        kernels.closed_loop_rhs(x, p, *sched, out)
        return out

    def sensitivity_rhs(self, sched, Y: np.ndarray, p: np.ndarray) -> np.ndarray:
        """[f_cl; vec(Ṡ)] for Y = [x, vec(S)] of shape (n, 78) (`eq:sensitivity system`, compiled)."""
        out = np.empty_like(Y)
        kernels.closed_loop_sensitivity_rhs(Y, p, *sched, out)
        return out

    def rhs_reference(self, sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return f(x, p, self.feedback(sched, x))

    def rhs_and_jacobians(self, sched, x: np.ndarray, p: np.ndarray):
        """f_cl, ∂f_cl/∂x = ∂f/∂x − ∂f/∂u K_LQR, ∂f_cl/∂p = ∂f/∂p (the Jacobians of `eq:sensitivity system`)."""
        value, fx, fu, fp = f_and_jacobians(x, p, self.feedback(sched, x))
        return value, fx - fu @ sched[2], fp

    def input_sensitivity(self, sched, S_x: np.ndarray) -> np.ndarray:
        """S^u = −K_LQR S^x (`eq:sensitivity u reduced`), with K_LQR from ``sched``."""
        return input_sensitivity(sched[2], S_x)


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
