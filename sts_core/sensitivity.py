"""Batched integration of a parametric closed loop and its sensitivity system (`eq:sensitivity system`):

    ẋ = φ(t,x,p),  Ṡ = ∂φ/∂x S + ∂φ/∂p,  x(t0) = x0,  S(t0) = 0,

for a whole batch of parameter vectors at once, with an explicit Dormand–Prince 5(4) pair, one
step size shared by the batch (the error of the worst sample decides, so every sample meets the
tolerance), PI step-size control and steps that land exactly on the output times.

Stiffness: the STS closed loop has eigenvalues of 175–430 1/s over most of the horizon and about
1.3e5 1/s in the last millisecond (the terminal layer of the LQR gain). An explicit method is
accurate there provided its step stays below its stability limit (≈ 3.3/|λ| for this pair); the error
control enforces that by itself, costing some tens of extra steps in the last millisecond, and the
gain K_LQR(t) is evaluated exactly (dense Riccati solution), never interpolated on a coarse grid.

A sample that fails (non-finite values, or an error that stays above tolerance while the step size
has collapsed) is frozen and recorded in ``status``; the others go on (diffrax's `Solution.result`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Callable

import numpy as np

from .system import ParametricSystem


class Status(IntEnum):
    SUCCESS = 0
    NONFINITE = 1
    STEP_SIZE_COLLAPSE = 2
    MAX_STEPS = 3


# Dormand & Prince (1980), RK5(4)7FM; FSAL.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])


@dataclass(frozen=True)
class Solution:
    """x (n, T, n_x); S_x (n, T, n_x, n_p) or None; status (n,) of :class:`Status` codes; counts per batch."""

    t: np.ndarray
    x: np.ndarray
    S_x: np.ndarray | None
    status: np.ndarray
    n_steps: int
    n_rejected: int
    n_rhs: int


def _stage(system, sched, Y, p, n_x, n_p, sensitivities):
    if not sensitivities:
        return system.rhs(sched, Y, p)
    value, jx, jp = system.rhs_and_jacobians(sched, Y[:, :n_x], p)
    S = Y[:, n_x:].reshape(-1, n_x, n_p)
    return np.concatenate([value, (jx @ S + jp).reshape(len(Y), -1)], axis=1)


def integrate(
    system: ParametricSystem,
    p: np.ndarray,
    t_eval: np.ndarray,
    *,
    sensitivities: bool = True,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    first_step: float = 1e-4,
    max_steps: int = 200_000,
    progress: Callable[[float], None] | None = None,
) -> Solution:
    """Integrate φ (and S when ``sensitivities``) for every row of ``p`` (n, n_p), output at ``t_eval``.

    ``t_eval[0]`` is t0. Tolerances apply to every component of x and of S:
    |error| ≤ atol + rtol·|value| in the RMS norm of each sample.
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or t_eval.size < 2 or np.any(np.diff(t_eval) <= 0) or not np.all(np.isfinite(t_eval)):
        raise ValueError("t_eval: output times must be a finite, strictly increasing 1-D grid of at least 2 points")
    if not (0 < rtol < 1 and atol > 0):
        raise ValueError(f"rtol/atol: need 0 < rtol < 1 and atol > 0, got rtol={rtol}, atol={atol}")
    n, n_x, n_p = len(p), system.n_x, system.n_p
    width = n_x + (n_x * n_p if sensitivities else 0)
    out = np.full((n, t_eval.size, width), np.nan)
    status = np.full(n, Status.SUCCESS, dtype=np.int8)

    Y = np.zeros((n, width))
    Y[:, :n_x] = system.x0
    out[:, 0] = Y
    active = np.arange(n)
    t, h, err_old = float(t_eval[0]), float(first_step), 1e-4
    h_min = 1e-14 * max(1.0, abs(t_eval[-1]))
    n_steps = n_rejected = n_rhs = 0
    k1 = None
    i_next = 1
    while i_next < t_eval.size and active.size:
        if n_steps + n_rejected >= max_steps:
            status[active] = Status.MAX_STEPS
            break
        t_next = t_eval[i_next]
        landing = t + h >= t_next - 1e-12 * max(1.0, abs(t_next))
        h_step = t_next - t if landing else h
        sched = system.schedule(t + _C * h_step)
        Ya, pa = Y[active], p[active]
        if k1 is None:
            k1 = _stage(system, tuple(s[0] for s in sched), Ya, pa, n_x, n_p, sensitivities)
            n_rhs += 1
        ks = [k1]
        for i in range(1, 7):
            Yi = Ya + h_step * sum(a * k for a, k in zip(_A[i], ks) if a != 0.0)
            ks.append(_stage(system, tuple(s[i] for s in sched), Yi, pa, n_x, n_p, sensitivities))
        n_rhs += 6
        Y_new = Yi  # stage 7 is the 5th-order solution (FSAL)
        err = h_step * sum(e * k for e, k in zip(_E, ks) if e != 0.0)
        scale = atol + rtol * np.maximum(np.abs(Ya), np.abs(Y_new))
        err_norm = np.sqrt(np.mean((err / scale) ** 2, axis=1))
        bad = ~np.isfinite(err_norm) | ~np.all(np.isfinite(Y_new), axis=1)
        if bad.any():
            status[active[bad]] = Status.NONFINITE
            keep = ~bad
            active, k1 = active[keep], None
            continue
        worst = float(err_norm.max())
        if worst <= 1.0:
            t += h_step
            Y[active] = Y_new
            k1 = ks[6]
            n_steps += 1
            factor = min(5.0, max(0.2, 0.9 * worst ** -0.17 * err_old**0.04)) if worst > 0 else 5.0
            err_old = max(worst, 1e-4)
            if landing:
                out[active, i_next] = Y_new
                i_next += 1
                if progress is not None:
                    progress(t)
                h = max(h, h_step * factor) if h_step < h else h_step * factor
            else:
                h = h_step * factor
        else:
            n_rejected += 1
            h = h_step * max(0.2, 0.9 * worst ** -0.2)
            if h < h_min:
                # The batch cannot meet the tolerance: freeze the samples that fail it, go on with the rest.
                failing = err_norm > 1.0
                status[active[failing]] = Status.STEP_SIZE_COLLAPSE
                active, k1, h = active[~failing], (k1[~failing] if k1 is not None else None), h_min * 1e3
    # A failed sample keeps the outputs it reached before failing; the rest stay NaN.
    x = out[..., :n_x]
    S_x = out[..., n_x:].reshape(n, t_eval.size, n_x, n_p) if sensitivities else None
    return Solution(t_eval, x, S_x, status, n_steps, n_rejected, n_rhs)
