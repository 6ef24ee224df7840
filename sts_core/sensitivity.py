"""Batched integration of a parametric closed loop and its sensitivity system (`eq:sensitivity system`):

    ẋ = φ(t,x,p),  Ṡ = ∂φ/∂x S + ∂φ/∂p,  x(t0) = x0,  S(t0) = 0,

for a whole batch of parameter vectors at once, with an explicit Runge–Kutta pair (DOP853 by
default, Dormand–Prince 5(4) as an option; :mod:`sts_core.tableaux`), one step size shared by the
batch (the error of the worst sample decides, so every sample meets the tolerance), and steps that
land exactly on the output times.

Stiffness: the STS closed loop has eigenvalues of 175–430 1/s over most of the horizon and about
1.3e5 1/s in the last millisecond (the terminal layer of the LQR gain). An explicit method is
accurate there provided its step stays below its stability limit (a few units over |λ|); the error
control enforces that by itself, costing some tens of extra steps in the last millisecond, and the
gain K_LQR(t) is evaluated exactly (dense Riccati solution), never interpolated on a coarse grid.

A sample that fails (non-finite values, or an error that stays above tolerance while the step size
has collapsed) is frozen and recorded in ``status``; the others go on (diffrax's `Solution.result`).

A system that gives its batch right-hand sides as C callbacks (``compiled_stages``, see
:data:`STAGE_RHS`) has every stage of a step, the new state and the error norms computed in one
compiled call, threaded over blocks of samples; with its schedule as a C callback too
(``compiled_schedule``, :data:`SCHEDULE`) the step-size control of a one-thread integration (a task
on a worker) runs compiled as well, and nothing of the integration is left in Python. The operations
and their order are those of the stage-by-stage step, so the results are the same bits.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Callable

import numba
import numpy as np
from numba import carray, cfunc, njit, prange, types

from .system import ParametricSystem
from .tableaux import TABLEAUX, Tableau


ERROR_CONTROL = ("state", "all")  # the components the step-size control measures: x, or x and S


class Status(IntEnum):
    SUCCESS = 0
    NONFINITE = 1
    STEP_SIZE_COLLAPSE = 2
    MAX_STEPS = 3


@njit(cache=True)
def _stage_state_rows(lo, hi, Y, K, coeffs, n_stages, h, out):
    """out[r] = Y[r] + h Σ_{j<n_stages} coeffs[j] K[j, r] for lo <= r < hi, each entry summed in the order of j;
    K is (stages, n, width). The rows lo..hi of C-contiguous arrays are one flat run per stage, a loop that
    vectorises (per row, the loop over a short row did not)."""
    o = out[lo:hi].reshape(-1)
    for q in range(o.shape[0]):
        o[q] = 0.0
    for j in range(n_stages):
        w = h * coeffs[j]
        if w != 0.0:
            k = K[j, lo:hi].reshape(-1)
            for q in range(o.shape[0]):
                o[q] += w * k[q]
    y = Y[lo:hi].reshape(-1)
    for q in range(o.shape[0]):
        o[q] += y[q]


@njit(cache=True)
def _error_norm_rows(lo, hi, Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    """Error norm of samples lo..hi-1 (RMS over their first n_c components, scaled by atol + rtol max(|Y|,
    |Y_new|)); DOP853's combined 5th/3rd-order estimate when use_e3; inf where non-finite. The estimates
    err5, err3 summed stage by stage over the rows (each entry in the order of the stages)."""
    m = hi - lo
    err5 = np.zeros((m, n_c))
    err3 = np.zeros((m, n_c))
    for j in range(K.shape[0]):
        for r in range(m):
            for c in range(n_c):
                err5[r, c] += e5[j] * K[j, lo + r, c]
        if use_e3:
            for r in range(m):
                for c in range(n_c):
                    err3[r, c] += e3[j] * K[j, lo + r, c]
    for r in range(m):
        i = lo + r
        s5 = 0.0
        s3 = 0.0
        for c in range(n_c):
            scale = atol + rtol * max(abs(Y[i, c]), abs(Y_new[i, c]))
            s5 += (err5[r, c] / scale) ** 2
            s3 += (err3[r, c] / scale) ** 2
        if use_e3:
            denom = s5 + 0.01 * s3
            norm = abs(h) * s5 / np.sqrt(denom * n_c) if denom > 0 else 0.0
        else:
            norm = abs(h) * np.sqrt(s5 / n_c)
        out[i] = norm if np.isfinite(norm) else np.inf


# Batch loops as separate functions, threaded and serial (see sts_core.systems.sts.kernels for why), the
# threaded ones over blocks of STAGE_BLOCK rows. Below this batch size the serial ones run: numba's OpenMP
# workers spin-wait on a loaded machine.
PARALLEL_MIN_BATCH = 64
STAGE_BLOCK = 16  # samples per block of the threaded loops


@njit(parallel=True, cache=True)
def _stage_state_parallel(Y, K, coeffs, n_stages, h, out):
    n = Y.shape[0]
    for j in prange((n + STAGE_BLOCK - 1) // STAGE_BLOCK):
        _stage_state_rows(j * STAGE_BLOCK, min(n, (j + 1) * STAGE_BLOCK), Y, K, coeffs, n_stages, h, out)


@njit(cache=True)
def _stage_state_serial(Y, K, coeffs, n_stages, h, out):
    _stage_state_rows(0, Y.shape[0], Y, K, coeffs, n_stages, h, out)


@njit(parallel=True, cache=True)
def _error_norms_parallel(Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    n = Y.shape[0]
    for j in prange((n + STAGE_BLOCK - 1) // STAGE_BLOCK):
        _error_norm_rows(j * STAGE_BLOCK, min(n, (j + 1) * STAGE_BLOCK), Y, Y_new, K, e5, e3, use_e3, h, rtol, atol,
                         n_c, out)


@njit(cache=True)
def _error_norms_serial(Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    _error_norm_rows(0, Y.shape[0], Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out)


# A system may give its batch right-hand sides as C callbacks, ``system.compiled_stages = (rhs,
# sensitivity_rhs)``: numba ``cfunc`` of STAGE_RHS (number of samples; their states (n, width) and
# parameters (n, n_p); the stage's schedule as one row of floats, the system's own layout; the output
# (n, width); all C-contiguous). Then all the stages of a step, the new state and the error norms are
# one compiled call: the operations of the Python step below, in the same order (the same bits). The
# schedule rows come from ``system.stage_schedule(times)`` when it has one (compiled too), else from
# ``system.schedule`` stacked.
STAGE_RHS = types.void(types.int64, types.CPointer(types.float64), types.CPointer(types.float64),
                       types.CPointer(types.float64), types.CPointer(types.float64))


@njit(cache=True)
def _attempt_block(lo, hi, rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi, Y_new,
                   err):
    """Samples lo..hi-1: stage 0 when ``first``, stages 1..n_s-1, y_new, its stage f(t+h, y_new) and the
    error norm over the first n_c components. K is (n_s + 1, n, width); ``table`` (n_s + 1, m) the schedule at the
    stage times, one row per stage."""
    m = hi - lo
    if first:
        rhs(m, Y[lo:hi].ctypes, P[lo:hi].ctypes, table[0].ctypes, K[0, lo:hi].ctypes)
    for i in range(1, n_s):
        _stage_state_rows(lo, hi, Y, K, a[i], i, h, Yi)
        rhs(m, Yi[lo:hi].ctypes, P[lo:hi].ctypes, table[i].ctypes, K[i, lo:hi].ctypes)
    _stage_state_rows(lo, hi, Y, K, b, n_s, h, Y_new)
    rhs(m, Y_new[lo:hi].ctypes, P[lo:hi].ctypes, table[n_s].ctypes, K[n_s, lo:hi].ctypes)
    _error_norm_rows(lo, hi, Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, err)


@njit(parallel=True, cache=True)
def _attempt_parallel(rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi, Y_new, err):
    n = Y.shape[0]
    for j in prange((n + STAGE_BLOCK - 1) // STAGE_BLOCK):
        _attempt_block(j * STAGE_BLOCK, min(n, (j + 1) * STAGE_BLOCK), rhs, Y, K, P, table, a, b, n_s, h, e5, e3,
                       use_e3, rtol, atol, n_c, first, Yi, Y_new, err)


@njit(cache=True)
def _attempt_serial(rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi, Y_new, err):
    _attempt_block(0, Y.shape[0], rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi,
                   Y_new, err)


# A system that also gives its schedule as a C callback, ``system.compiled_schedule = (schedule, data,
# row_width)``: ``schedule`` a numba ``cfunc`` of SCHEDULE (number of times; the times; ``data``, the
# system's tables packed as one float64 array; the output rows (n, row_width)), the rows those of
# ``stage_schedule``, has its whole integration run compiled (:func:`_integrate_compiled`): the loop below,
# step for step, without ~70 µs of Python per step (a 50-sample chunk takes ~800 steps).
SCHEDULE = types.void(types.int64, types.CPointer(types.float64), types.CPointer(types.float64),
                      types.CPointer(types.float64))


@njit(cache=True)
def _integrate_compiled(rhs, schedule, sched_data, row_width, Ya, pa, t_eval, a, b, stage_times, e5, e3, use_e3, n_s,
                        exponent, rtol, atol, n_c, h, h_min, max_steps, out, status):
    """The step loop of :func:`integrate` for compiled stages and schedule, one thread: the same operations
    in the same order (the same bits). ``Ya`` (n, width) the initial states, ``out`` (n, T, width) with its
    first time filled, ``status`` (n,) all SUCCESS; returns (n_steps, n_rejected, n_rhs). (A threaded
    batch keeps the Python loop around the threaded step: a second compiled loop would double the compile
    time of a first run for a per-step cost that large batches do not notice.)"""
    n, width = Ya.shape
    active = np.arange(n)
    Ka = np.empty((n_s + 1, n, width))
    Yi = np.empty((n, width))
    Y_new = np.empty((n, width))
    err = np.empty(n)
    flat = np.empty((n_s + 1, row_width))
    times = np.empty(n_s + 1)
    t = t_eval[0]
    n_steps = n_rejected = n_rhs = 0
    have_k1 = False
    i_next = 1
    T = t_eval.shape[0]
    while i_next < T and active.shape[0] > 0:
        if n_steps + n_rejected >= max_steps:
            for r in range(active.shape[0]):
                status[active[r]] = 3  # Status.MAX_STEPS
            break
        t_next = t_eval[i_next]
        landing = t + h >= t_next - 1e-12 * max(1.0, abs(t_next))
        h_step = t_next - t if landing else h
        for k in range(n_s + 1):
            times[k] = t + stage_times[k] * h_step
        schedule(n_s + 1, times.ctypes, sched_data.ctypes, flat.ctypes)
        _attempt_serial(rhs, Ya, Ka, pa, flat, a, b, n_s, h_step, e5, e3, use_e3, rtol, atol, n_c, not have_k1, Yi,
                        Y_new, err)
        n_rhs += n_s + (0 if have_k1 else 1)
        have_k1 = True
        m = active.shape[0]
        keep = np.empty(m, dtype=np.bool_)
        all_kept = True
        any_kept = False
        worst = -np.inf
        for r in range(m):
            ok = np.isfinite(err[r])
            if ok:
                for c in range(width):
                    if not np.isfinite(Ka[n_s, r, c]):
                        ok = False
                        break
            keep[r] = ok
            if ok:
                any_kept = True
                if err[r] > worst:
                    worst = err[r]
            else:
                all_kept = False
        if not any_kept:
            worst = 0.0
        if not all_kept:
            for r in range(m):
                if not keep[r]:
                    status[active[r]] = 1  # Status.NONFINITE
        elif worst <= 1.0:
            t += h_step
            Ya, Y_new = Y_new, Ya
            for r in range(m):  # explicit loops here and below: numba's array assignment is slow to compile
                for c in range(width):
                    Ka[0, r, c] = Ka[n_s, r, c]
            n_steps += 1
            factor = min(10.0, 0.9 * worst ** exponent) if worst > 0 else 10.0
            if landing:
                for r in range(m):
                    for c in range(width):
                        out[active[r], i_next, c] = Ya[r, c]
                i_next += 1
                h = max(h, h_step * factor)
            else:
                h = h_step * factor
            continue
        else:
            n_rejected += 1
            h = h_step * max(0.2, 0.9 * worst ** exponent)
            if h >= h_min:
                continue
            for r in range(m):
                keep[r] = err[r] <= 1.0
                if not keep[r]:
                    status[active[r]] = 2  # Status.STEP_SIZE_COLLAPSE
            h = h_step
        # the samples kept, in order (states and parameters in place, the stages into a smaller array)
        m_new = 0
        K_kept = np.empty((n_s + 1, int(keep.sum()), width))
        for r in range(m):
            if keep[r]:
                active[m_new] = active[r]
                for c in range(width):
                    Ya[m_new, c] = Ya[r, c]
                    for k in range(n_s + 1):
                        K_kept[k, m_new, c] = Ka[k, r, c]
                for c in range(pa.shape[1]):
                    pa[m_new, c] = pa[r, c]
                m_new += 1
        active, Ya, pa, Ka = active[:m_new], Ya[:m_new], pa[:m_new], K_kept
        Yi = np.empty((m_new, width))
        Y_new = np.empty((m_new, width))
        err = np.empty(m_new)
    return n_steps, n_rejected, n_rhs


def _still(n, Y, P, table, out):
    """A stand-in right-hand side of :data:`STAGE_RHS` for states of width 1: ẏ = 0."""
    o = carray(out, (n,))
    for i in range(n):
        o[i] = 0.0


def _no_schedule(n, times, data, out):
    """A stand-in :data:`SCHEDULE` that writes nothing."""


class _StandIn:
    """A one-state system with stand-in callbacks, for :func:`compile_step_loop`."""

    n_x, n_p, x0 = 1, 1, np.zeros(1)

    def __init__(self):
        rhs = cfunc(STAGE_RHS, cache=True)(_still)
        self.compiled_stages = (rhs, rhs)
        self.compiled_schedule = (cfunc(SCHEDULE, cache=True)(_no_schedule), np.zeros(1), 1)


def compile_step_loop() -> None:
    """The compiled step loop (:func:`_integrate_compiled`) compiled, or loaded from numba's cache, through
    :func:`integrate` with stand-in callbacks: its machine code depends on the callbacks' signatures only, so
    a process can compile it apart from, and while another compiles, a system's callbacks (one sample: the
    one-thread path, where the loop runs)."""
    integrate(_StandIn(), np.zeros((1, 1)), np.array([0.0, 1e-3]), sensitivities=False)


def _stage_state(Y, *args):
    (_stage_state_parallel if len(Y) >= PARALLEL_MIN_BATCH else _stage_state_serial)(Y, *args)


def _error_norms(Y, *args):
    (_error_norms_parallel if len(Y) >= PARALLEL_MIN_BATCH else _error_norms_serial)(Y, *args)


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
    if hasattr(system, "sensitivity_rhs"):  # a fused kernel, when the system has one
        return system.sensitivity_rhs(sched, Y, p)
    value, jx, jp = system.rhs_and_jacobians(sched, Y[:, :n_x], p)
    S = Y[:, n_x:].reshape(-1, n_x, n_p)
    return np.concatenate([value, (jx @ S + jp).reshape(len(Y), -1)], axis=1)


def _solution(t_eval, out, n_x, n_p, sensitivities, status, n_steps, n_rejected, n_rhs) -> Solution:
    """x and S_x from the stacked outputs; a failed sample keeps the outputs it reached before failing
    (the rest stay NaN)."""
    S_x = out[..., n_x:].reshape(len(out), t_eval.size, n_x, n_p) if sensitivities else None
    return Solution(t_eval, out[..., :n_x], S_x, status, n_steps, n_rejected, n_rhs)


def integrate(
    system: ParametricSystem,
    p: np.ndarray,
    t_eval: np.ndarray,
    *,
    sensitivities: bool = True,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    method: str = "dop853",
    error_control: str = "state",
    y0: np.ndarray | None = None,
    first_step: float = 1e-4,
    max_steps: int = 200_000,
    progress: Callable[[float], None] | None = None,
) -> Solution:
    """Integrate φ (and S when ``sensitivities``) for every row of ``p`` (n, n_p), output at ``t_eval``.

    ``t_eval[0]`` is t0, where x = system.x0 and S = 0 unless ``y0`` (n, n_x [+ n_x·n_p]) gives the
    initial [x, vec(S)] of each sample (S row-major). The tolerances, |error| ≤ atol + rtol·|value| in the
    RMS norm of each sample, apply to the components of x (``error_control="state"``) or of x and S
    (``"all"``). With "state", S is integrated on the steps that x's error chose: it is then the
    derivative of the computed x with respect to p (internal numerical differentiation, Bock 1981)
    rather than a separately controlled solution; on the STS closed loop it halves the cost of a
    sensitivity integration (808 steps for 50 samples, against 1,082 and 157 rejected with "all") and its
    over-approximations stay within 1.3e-7 of their width of the independent path (5.3e-8 with "all";
    `workflow.accuracy`). ``progress(t)`` is called at each output time reached.
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or t_eval.size < 2 or np.any(np.diff(t_eval) <= 0) or not np.all(np.isfinite(t_eval)):
        raise ValueError("t_eval: output times must be a finite, strictly increasing 1-D grid of at least 2 points")
    if not (0 < rtol < 1 and atol > 0):
        raise ValueError(f"rtol/atol: need 0 < rtol < 1 and atol > 0, got rtol={rtol}, atol={atol}")
    if method not in TABLEAUX:
        raise ValueError(f"method: expected one of {sorted(TABLEAUX)}, got {method!r}")
    if error_control not in ERROR_CONTROL:
        raise ValueError(f"error_control: expected one of {list(ERROR_CONTROL)}, got {error_control!r}")
    tab: Tableau = TABLEAUX[method]
    n_s = tab.stages
    stage_times = np.append(tab.c, 1.0)
    e3 = tab.e3 if tab.e3 is not None else np.zeros_like(tab.e5)
    exponent = -1.0 / tab.order
    n, n_x, n_p = len(p), system.n_x, system.n_p
    if p.shape[1] != n_p:
        raise ValueError(f"p: expected parameter vectors of length {n_p}, got shape {p.shape}")
    width = n_x + (n_x * n_p if sensitivities else 0)
    n_c = n_x if error_control == "state" else width  # the components in the error norm (leading ones)
    out = np.full((n, t_eval.size, width), np.nan)
    status = np.full(n, Status.SUCCESS, dtype=np.int8)

    Ya = np.zeros((n, width))  # states of the samples still active, in the order of `active`
    Ya[:, :n_x] = system.x0
    if y0 is not None:
        Ya[...] = np.broadcast_to(np.asarray(y0, dtype=float), Ya.shape)
    out[:, 0] = Ya
    active, pa = np.arange(n), p.copy()
    Ka = np.empty((n_s + 1, n, width))  # stages and f(t+h, y_new); Ka[0] is carried across steps (FSAL)
    compiled = getattr(system, "compiled_stages", None)
    rhs_c = None if compiled is None else compiled[1 if sensitivities else 0]
    stage_schedule = getattr(system, "stage_schedule", None)  # the schedule rows, compiled, if the system has them
    a_rows = np.ascontiguousarray(tab.a)
    t, h = float(t_eval[0]), float(first_step)
    h_min = 1e-14 * max(1.0, abs(t_eval[-1]))
    compiled_schedule = getattr(system, "compiled_schedule", None)
    threaded = len(Ya) >= PARALLEL_MIN_BATCH and numba.get_num_threads() > 1
    if rhs_c is not None and compiled_schedule is not None and progress is None and not threaded:
        schedule_c, data, row_width = compiled_schedule
        counts = _integrate_compiled(rhs_c, schedule_c,
                                     np.ascontiguousarray(data, dtype=float), int(row_width), Ya, pa, t_eval, a_rows,
                                     tab.b, stage_times, tab.e5, e3, tab.e3 is not None, n_s, exponent, rtol, atol, n_c, h,
                                     h_min, int(max_steps), out, status)
        return _solution(t_eval, out, n_x, n_p, sensitivities, status, *(int(c) for c in counts))
    n_steps = n_rejected = n_rhs = 0
    have_k1 = False
    i_next = 1
    while i_next < t_eval.size and active.size:
        if n_steps + n_rejected >= max_steps:
            status[active] = Status.MAX_STEPS
            break
        t_next = t_eval[i_next]
        landing = t + h >= t_next - 1e-12 * max(1.0, abs(t_next))
        h_step = t_next - t if landing else h
        Yi = np.empty_like(Ya)
        Y_new = np.empty_like(Ya)
        err_norm = np.empty(active.size)
        if rhs_c is not None:
            flat = (stage_schedule(t + stage_times * h_step) if stage_schedule is not None else
                    np.concatenate([np.ascontiguousarray(s, dtype=float).reshape(n_s + 1, -1)
                                    for s in system.schedule(t + stage_times * h_step)], axis=1))
            attempt = _attempt_parallel if len(Ya) >= PARALLEL_MIN_BATCH else _attempt_serial
            attempt(rhs_c, Ya, Ka, pa, flat, a_rows, tab.b, n_s, h_step, tab.e5, e3, tab.e3 is not None, rtol, atol,
                    n_c, not have_k1, Yi, Y_new, err_norm)
            n_rhs += n_s + (not have_k1)
            have_k1 = True
        else:
            sched = system.schedule(t + stage_times * h_step)
            if not have_k1:
                Ka[0] = _stage(system, tuple(s[0] for s in sched), Ya, pa, n_x, n_p, sensitivities)
                n_rhs += 1
                have_k1 = True
            for i in range(1, n_s):
                _stage_state(Ya, Ka, tab.a[i], i, h_step, Yi)
                Ka[i] = _stage(system, tuple(s[i] for s in sched), Yi, pa, n_x, n_p, sensitivities)
            _stage_state(Ya, Ka, tab.b, n_s, h_step, Y_new)
            Ka[n_s] = _stage(system, tuple(s[n_s] for s in sched), Y_new, pa, n_x, n_p, sensitivities)
            n_rhs += n_s
            _error_norms(Ya, Y_new, Ka, tab.e5, e3, tab.e3 is not None, h_step, rtol, atol, n_c, err_norm)
        keep = np.isfinite(err_norm) & np.all(np.isfinite(Ka[n_s]), axis=1)
        worst = float(err_norm[keep].max()) if keep.any() else 0.0
        if not keep.all():
            status[active[~keep]] = Status.NONFINITE
        elif worst <= 1.0:
            t += h_step
            Ya = Y_new
            Ka[0] = Ka[n_s]
            n_steps += 1
            factor = min(10.0, 0.9 * worst**exponent) if worst > 0 else 10.0
            if landing:
                out[active, i_next] = Ya
                i_next += 1
                if progress is not None:
                    progress(t)
                h = max(h, h_step * factor)  # a step shortened to land does not shrink the next
            else:
                h = h_step * factor
            continue
        else:
            n_rejected += 1
            h = h_step * max(0.2, 0.9 * worst**exponent)
            if h >= h_min:
                continue
            # The batch cannot meet the tolerance: freeze the samples that fail it, go on with the rest.
            keep = err_norm <= 1.0
            status[active[~keep]] = Status.STEP_SIZE_COLLAPSE
            h = h_step
        active, Ya, pa, Ka = active[keep], Ya[keep], pa[keep], np.ascontiguousarray(Ka[:, keep])
    return _solution(t_eval, out, n_x, n_p, sensitivities, status, n_steps, n_rejected, n_rhs)
