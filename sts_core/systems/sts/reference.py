"""The nominal reference: planned state x̂(t) (`eq:MotionPlanning`, `eq:z2theta`) and the input û(t)
that realises it with the nominal parameters (`eq:Allocation`), at any time t in [0, tf]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .allocation import allocate
from .dynamics import _columns, f_and_jacobians
from .closed_forms import compiled_dynamics_values
from .planning import MotionPlan


@dataclass(frozen=True, eq=False)
class Reference:
    plan: MotionPlan
    input_weights: np.ndarray  # diag of W_u
    nonnegative_input: int | None = 3  # F_y >= 0

    @property
    def p_hat(self) -> np.ndarray:
        return self.plan.p_hat

    @property
    def tf(self) -> float:
        return self.plan.tf

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x̂(t) (..., 6) and û(t) (..., 4)."""
        theta, dtheta, ddtheta = self.plan.joints(t)
        x = np.concatenate([theta, dtheta], axis=-1)
        p = np.broadcast_to(self.p_hat, x.shape[:-1] + (12,))
        # A_τ ξ = M θ̈ + F: with u = 0 the compiled b is −F.
        zero_u = np.zeros(x.shape[:-1] + (4,))
        vals = compiled_dynamics_values()(*_columns(x, p, zero_u))
        rhs = np.einsum("...ij,...j->...i", vals["M"], ddtheta) - vals["b"]
        return x, allocate(vals["A"], rhs, self.input_weights, self.nonnegative_input)


@dataclass(frozen=True, eq=False)
class TabulatedReference:
    """x̂(t), û(t), A(t) = ∂f/∂x and B2(t) = ∂f/∂u along the reference (`eq:LTV`), as piecewise
    quintic splines of exact values on nodes spaced ``spacing`` seconds apart.

    û, A and B2 are only continuous where the allocation's constraint F_y ≥ 0 becomes active or
    inactive, so the pieces are split exactly there (the switching times are found by root finding
    on the unconstrained F_y); within a piece everything is smooth. Evaluating the exact reference
    costs about 1 ms per call, the table (one PPoly) 14 µs for all stage times of a step; the
    interpolation error is measured in the tests (below 1e-9 relative at the default spacing).
    """

    reference: Reference
    spacing: float = 1e-3

    def __post_init__(self) -> None:
        from math import factorial

        from scipy.interpolate import PPoly, make_interp_spline
        from scipy.optimize import brentq


        tf = self.reference.tf
        free = Reference(self.reference.plan, self.reference.input_weights, None)
        k = self.reference.nonnegative_input
        breaks = [0.0]
        if k is not None:
            grid = np.linspace(0.0, tf, int(np.ceil(tf / self.spacing)) + 1)
            g = free(grid)[1][:, k]
            for i in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0):
                breaks.append(brentq(lambda s: float(free(s)[1][k]), grid[i], grid[i + 1], xtol=1e-14, rtol=1e-15))
        breaks.append(tf)
        pieces = []
        for a, b in zip(breaks[:-1], breaks[1:]):
            nodes = np.linspace(a, b, max(int(np.ceil((b - a) / self.spacing)), 5) + 1)
            x_hat, u_hat = self.reference(nodes)
            A, _, B2 = linearise(self.reference, nodes)
            values = np.concatenate([x_hat, u_hat, A.reshape(-1, 36), B2.reshape(-1, 24)], axis=1)
            pieces.append(make_interp_spline(nodes, values, k=5))
        # All pieces as one piecewise polynomial (local Taylor coefficients on every knot interval,
        # as PPoly.from_spline does for 1-D data): one compiled evaluation per call.
        left = np.concatenate([np.unique(s.t)[:-1] for s in pieces])
        coeffs = np.concatenate([np.stack([s(np.unique(s.t)[:-1], nu=m) / factorial(m) for m in range(5, -1, -1)])
                                 for s in pieces], axis=1)
        object.__setattr__(self, "breaks", np.array(breaks))
        object.__setattr__(self, "_table", PPoly(coeffs, np.append(left, tf), extrapolate=True))

    @property
    def tf(self) -> float:
        return self.reference.tf

    @property
    def p_hat(self) -> np.ndarray:
        return self.reference.p_hat

    @property
    def table(self):
        """The piecewise-quintic table of [x̂, û, A, B2] (a ``scipy.interpolate.PPoly``), read-only."""
        return self._table

    def __call__(self, t: np.ndarray):
        """x̂ (..., 6), û (..., 4), A (..., 6, 6), B2 (..., 6, 4) at times t."""
        t = np.asarray(t, dtype=float)
        out = self._table(t.ravel()).reshape(t.shape + (70,))
        return (out[..., :6], out[..., 6:10], out[..., 10:46].reshape(t.shape + (6, 6)),
                out[..., 46:].reshape(t.shape + (6, 4)))


def linearise(reference: Reference, t: np.ndarray):
    """A(t) = ∂f/∂x, B1(t) = ∂f/∂p, B2(t) = ∂f/∂u at (x̂(t), p̂, û(t)) (`eq:LTV`), exact Jacobians."""
    x_hat, u_hat = reference(t)
    _, A, B2, B1 = f_and_jacobians(x_hat, reference.p_hat, u_hat)
    return A, B1, B2
