"""Compiled per-sample kernels of the STS closed loop (numba), for the batched integrator's hot loop.

Same equations as :mod:`sts_core.systems.sts.dynamics` and :mod:`sts_core.systems.sts.closed_loop` (the NumPy versions, which
the tests compare these against), fused per sample so that nothing but the batch loop is left:
f_cl of `eq:Nonlinear` and the sensitivity right-hand side of `eq:sensitivity system`,
Ṡ = (∂f/∂x − ∂f/∂u K_LQR) S + ∂f/∂p, with ∂θ̈/∂q = M⁻¹ ∂r/∂q (see :func:`sts_core.systems.sts.closed_forms.compiled_dynamics`).
The model terms come from ``_generated.py`` (printed from :mod:`sts_core.systems.sts.model`). Small products are
written as loops: numba's ``@`` calls BLAS, whose per-call cost dominates at these sizes.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import carray, cfunc, njit, prange

from . import _generated
from ...fma import fma
from ...hermite import packed_rows
from ...sensitivity import PARALLEL_MIN_BATCH, SCHEDULE, STAGE_RHS

# Inlined into the batch loops (numba IR), reading elements and passing tuples, so that the model's terms stay in
# registers: with scratch arrays and calls, a simulation's right-hand side took 1.4-1.7x as long.
_mass_and_forcing = njit(cache=True, inline="always")(_generated.mass_and_forcing)
_residual_jacobians = njit(cache=True, inline="always")(_generated.residual_jacobians)


@njit(cache=True, inline="always")
def trig(Y, i):
    """The sines and cosines of codegen.TRIG at x = Y[i]: θ1, θ2, θ3 from six library calls, and θ1+θ2,
    θ2+θ3, θ1+θ2+θ3 by the angle-sum identities (a few roundings, against six more calls)."""
    s1, c1 = math.sin(Y[i, 0]), math.cos(Y[i, 0])
    s2, c2 = math.sin(Y[i, 1]), math.cos(Y[i, 1])
    s3, c3 = math.sin(Y[i, 2]), math.cos(Y[i, 2])
    s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
    return (s1, c1, s2, c2, s3, c3, s12, c12, s2 * c3 + c2 * s3, c2 * c3 - s2 * s3, s12 * c3 + c12 * s3,
            c12 * c3 - s12 * s3)


# Offsets in the flat tuples of _generated: mass_and_forcing returns M (3×3), A_τ (3×4), b (3); residual_jacobians
# returns ∂r/∂x (3×6), ∂r/∂p (3×12); each row-major.
_A, _B = 9, 21
_DRDP = 18


# A stage's schedule S is one row [x̂ (6), û (4), K_LQR (4×6, row-major)] (34), as STSClosedLoop.schedule stacks it:
# x̂_c = S[c], û_r = S[6 + r], K_LQR[r, c] = S[10 + 6 r + c].
@njit(cache=True, inline="always")
def _input(Y, i, S, r):
    """u_r = û_r − K_LQR[r] (x − x̂) at x = Y[i, :6]."""
    acc = S[6 + r]
    for c in range(6):
        acc -= S[10 + 6 * r + c] * (Y[i, c] - S[c])
    return acc


@njit(cache=True, inline="always")
def _accelerations(Y, P, i, S, tr):
    """(u, M_A_b, M⁻¹, θ̈): u = û − K_LQR(x − x̂), the flat M, A_τ, b of :func:`_generated.mass_and_forcing`,
    M⁻¹ (flat, row-major) and θ̈ = M⁻¹(A_τu − F), at x = Y[i, :6], p = P[i], tr = :func:`trig` (Y, i)."""
    u = (_input(Y, i, S, 0), _input(Y, i, S, 1), _input(Y, i, S, 2), _input(Y, i, S, 3))
    mab = _mass_and_forcing(tr, (Y[i, 3], Y[i, 4], Y[i, 5]),
                            (P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4], P[i, 5], P[i, 6], P[i, 7], P[i, 8], P[i, 9],
                             P[i, 10], P[i, 11]), u)
    a, b, c, d, e, f, g, h, k = mab[0], mab[1], mab[2], mab[3], mab[4], mab[5], mab[6], mab[7], mab[8]
    A, B, C = e * k - f * h, f * g - d * k, d * h - e * g
    det = a * A + b * B + c * C
    Minv = (A / det, (c * h - b * k) / det, (b * f - c * e) / det,
            B / det, (a * k - c * g) / det, (c * d - a * f) / det,
            C / det, (b * g - a * h) / det, (a * e - b * d) / det)
    b0, b1, b2 = mab[_B], mab[_B + 1], mab[_B + 2]
    acc = (Minv[0] * b0 + Minv[1] * b1 + Minv[2] * b2,
           Minv[3] * b0 + Minv[4] * b1 + Minv[5] * b2,
           Minv[6] * b0 + Minv[7] * b1 + Minv[8] * b2)
    return u, mab, Minv, acc


@njit(cache=True, inline="always")
def _rhs_one(X, P, i, S, out):
    """out[i] = f_cl(t, X[i], P[i]); S the schedule row at the stage time."""
    acc = _accelerations(X, P, i, S, trig(X, i))[3]
    out[i, 0], out[i, 1], out[i, 2] = X[i, 3], X[i, 4], X[i, 5]
    out[i, 3], out[i, 4], out[i, 5] = acc[0], acc[1], acc[2]


@njit(cache=True)
def _rhs_block(lo, hi, X, P, S, out):
    """out[i] = f_cl(t, X[i], P[i]) for lo <= i < hi; S the schedule row at the stage time."""
    for i in range(lo, hi):
        _rhs_one(X, P, i, S, out)


@njit(cache=True, inline="always")
def _sensitivity_one(Y, P, i, S, jx, out):
    """out[i] = [f_cl; vec(Ṡ)] for Y[i] = [x; vec(S)] (S row-major 6×12) (`eq:sensitivity system`); jx (3, 6)
    scratch; the products of Ṡ summed in fused multiply-adds (:func:`sts_core.fma.fma`)."""
    tr = trig(Y, i)
    u, mab, minv, acc = _accelerations(Y, P, i, S, tr)
    jac = _residual_jacobians(tr, (Y[i, 3], Y[i, 4], Y[i, 5]),
                              (P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4], P[i, 5], P[i, 6], P[i, 7], P[i, 8],
                               P[i, 9], P[i, 10], P[i, 11]), u, acc)
    for c in range(6):  # G = ∂r/∂x − A_τ K_LQR, then the bottom rows of ∂f_cl/∂x = M⁻¹ G
        k0, k1, k2, k3 = S[10 + c], S[16 + c], S[22 + c], S[28 + c]  # column c of K_LQR
        g0 = jac[c] - (mab[_A] * k0 + mab[_A + 1] * k1 + mab[_A + 2] * k2 + mab[_A + 3] * k3)
        g1 = jac[6 + c] - (mab[_A + 4] * k0 + mab[_A + 5] * k1 + mab[_A + 6] * k2 + mab[_A + 7] * k3)
        g2 = jac[12 + c] - (mab[_A + 8] * k0 + mab[_A + 9] * k1 + mab[_A + 10] * k2 + mab[_A + 11] * k3)
        for r in range(3):
            jx[r, c] = fma(minv[3 * r + 2], g2, fma(minv[3 * r + 1], g1, minv[3 * r] * g0))
    for r in range(3):
        out[i, r] = Y[i, 3 + r]
        out[i, 3 + r] = acc[r]
    for r in range(3):
        for c in range(12):
            out[i, 6 + 12 * r + c] = Y[i, 6 + 12 * (3 + r) + c]  # d/dt S[θ rows] = S[θ̇ rows]
            acc_s = fma(minv[3 * r + 2], jac[_DRDP + 24 + c],
                        fma(minv[3 * r + 1], jac[_DRDP + 12 + c], minv[3 * r] * jac[_DRDP + c]))
            for k in range(6):
                acc_s = fma(jx[r, k], Y[i, 6 + 12 * k + c], acc_s)
            out[i, 42 + 12 * r + c] = acc_s


@njit(cache=True)
def _sensitivity_block(lo, hi, Y, P, S, out):
    """out[i] = [f_cl; vec(Ṡ)] for lo <= i < hi (:func:`_sensitivity_one`)."""
    jx = np.empty((3, 6))
    for i in range(lo, hi):
        _sensitivity_one(Y, P, i, S, jx, out)


# Each batch loop twice, as separate functions (numba's cache keys on the function, so one function
# compiled both ways would share one cache entry; a factory of closures would not be cacheable): threaded
# over blocks of the batch, and serial. Small batches go serial: numba's OpenMP workers spin-wait, and on
# a loaded machine a threaded call on a handful of samples was measured up to 400x slower than the
# serial one (0.25 s → 95 s per integration).
BLOCK = 16


@njit(parallel=True, cache=True)
def _rhs_parallel(X, P, S, out):
    n = X.shape[0]
    for j in prange((n + BLOCK - 1) // BLOCK):
        _rhs_block(j * BLOCK, min(n, (j + 1) * BLOCK), X, P, S, out)


@njit(cache=True)
def _rhs_serial(X, P, S, out):
    _rhs_block(0, X.shape[0], X, P, S, out)


@njit(parallel=True, cache=True)
def _sensitivity_parallel(Y, P, S, out):
    n = Y.shape[0]
    for j in prange((n + BLOCK - 1) // BLOCK):
        _sensitivity_block(j * BLOCK, min(n, (j + 1) * BLOCK), Y, P, S, out)


@njit(cache=True)
def _sensitivity_serial(Y, P, S, out):
    _sensitivity_block(0, Y.shape[0], Y, P, S, out)


def _row(x_hat, u_hat, K) -> np.ndarray:
    return np.concatenate([np.ravel(x_hat), np.ravel(u_hat), np.ravel(K)]).astype(float)


def closed_loop_rhs(X, P, x_hat, u_hat, K, out):
    """out[i] = f_cl(t, X[i], P[i]) for the batch at one time's schedule (threaded for large batches)."""
    (_rhs_parallel if len(X) >= PARALLEL_MIN_BATCH else _rhs_serial)(X, P, _row(x_hat, u_hat, K), out)


def closed_loop_sensitivity_rhs(Y, P, x_hat, u_hat, K, out):
    """out[i] = [f_cl; vec(Ṡ)] for the batch at one time's schedule (threaded for large batches)."""
    (_sensitivity_parallel if len(Y) >= PARALLEL_MIN_BATCH else _sensitivity_serial)(Y, P, _row(x_hat, u_hat, K), out)


# The batch right-hand sides as C callbacks of the compiled step (sts_core.sensitivity.STAGE_RHS): each sample at
# its own schedule row.
@njit(cache=True)
def _rhs_rows(n, X, P, rows, out):
    """out[i] = f_cl(t_i, X[i], P[i]), each sample at its own time's row."""
    for i in range(n):
        _rhs_one(X, P, i, rows[i], out)


@njit(cache=True)
def _sensitivity_rows(n, Y, P, rows, out):
    """out[i] = [f_cl; vec(Ṡ)] at (t_i, Y[i], P[i]), each sample at its own time's row."""
    jx = np.empty((3, 6))
    for i in range(n):
        _sensitivity_one(Y, P, i, rows[i], jx, out)


def stage_rhs(n, y, p, sched, out):
    _rhs_rows(n, carray(y, (n, 6)), carray(p, (n, 12)), carray(sched, (n, 34)), carray(out, (n, 6)))


def stage_sensitivity_rhs(n, y, p, sched, out):
    _sensitivity_rows(n, carray(y, (n, 78)), carray(p, (n, 12)), carray(sched, (n, 34)), carray(out, (n, 78)))


@njit(cache=True)
def _count_below(a, v, right):
    """np.searchsorted(a, v, side="right" if right else "left") for a sorted 1-D ``a`` and a scalar ``v``, by
    bisection (numba's searchsorted took seconds to compile, in every worker of a first run)."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v or (right and a[mid] == v):
            lo = mid + 1
        else:
            hi = mid
    return lo


# The reference's PPoly evaluated as scipy does (its evaluate_poly1 order), for the Riccati right-hand side.
@njit(cache=True)
def _ppoly_segment(x, t):
    """The piece of a PPoly with breakpoints x (m+1,) that holds t (extrapolating), and t − its start."""
    i = min(max(_count_below(x, t, True) - 1, 0), x.shape[0] - 2)
    return i, t - x[i]


@njit(cache=True)
def _ppoly_columns(c, i, s, lo, hi, out, at):
    """out[at:at + hi − lo] = columns lo..hi−1 of a PPoly's piece i at the offset s, each in scipy's
    evaluate_poly1 order (the same bits), the columns side by side in the inner loop."""
    order = c.shape[0] - 1
    for j in range(hi - lo):
        out[at + j] = 0.0
    z = 1.0
    for kp in range(order + 1):
        for j in range(hi - lo):
            out[at + j] = out[at + j] + c[order - kp, i, lo + j] * z
        if kp < order:
            z *= s


@njit(cache=True)
def _matmul(A, B, out):
    """out = A B for small matrices (loops: numba's @ calls BLAS)."""
    for r in range(A.shape[0]):
        for k in range(B.shape[1]):
            acc = 0.0
            for q in range(A.shape[1]):
                acc += A[r, q] * B[q, k]
            out[r, k] = acc


@njit(cache=True)
def riccati_rhs(tau, y, tf, x, c, Q, R_inv):
    """dP/dτ = PA + AᵀP − P B2 R⁻¹ B2ᵀ P + Q at t = tf − τ (`eq:Ric` in reversed time), symmetrised;
    P = y (36,) row-major, A and B2 from the PPoly of [x̂, û, A, B2] (scipy's evaluation order)."""
    i, s = _ppoly_segment(x, tf - tau)
    AB = np.empty(60)  # A (6×6) then B2 (6×4), row-major: columns 10:70 of the table
    _ppoly_columns(c, i, s, 10, 70, AB, 0)
    P = y.reshape(6, 6)
    A = AB[:36].reshape(6, 6)
    PB, PBR = np.empty((6, 4)), np.empty((6, 4))
    _matmul(P, AB[36:].reshape(6, 4), PB)
    _matmul(PB, R_inv, PBR)
    dP = np.empty((6, 6))
    for r in range(6):
        for k in range(6):
            acc = Q[r, k]
            for q in range(6):
                acc += P[r, q] * A[q, k] + A[q, r] * P[q, k]
            for q in range(4):
                acc -= PBR[r, q] * PB[k, q]
            dP[r, k] = acc
    out = np.empty(36)
    for r in range(6):
        for k in range(6):
            out[6 * r + k] = 0.5 * (dP[r, k] + dP[k, r])
    return out


# The schedule as one C callback of the compiled integration (sts_core.sensitivity.SCHEDULE): the Hermite table of
# the closed loop (STSClosedLoop.table), packed behind its length.
def schedule(n, times, data, out):
    packed_rows(carray(times, (n,)), carray(data, (int(carray(data, (1,))[0]),)), 1, carray(out, (n, 34)))


_CALLBACKS = {"rhs": (STAGE_RHS, stage_rhs), "sensitivity_rhs": (STAGE_RHS, stage_sensitivity_rhs),
              "schedule": (SCHEDULE, schedule)}


@lru_cache(maxsize=None)
def callback(name: str):
    """The C callback ``name`` of :data:`_CALLBACKS`, compiled (or loaded from numba's cache) on first use,
    not at import: a process compiles only what it runs (the client of a run, none of them; on an empty
    cache all of them took 13 s at import)."""
    signature, fn = _CALLBACKS[name]
    return cfunc(signature, cache=True)(fn)
