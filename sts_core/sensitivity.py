"""Batched integration of a parametric closed loop and its sensitivity system (`eq:sensitivity system`):

    ẋ = φ(t,x,p),  Ṡ = ∂φ/∂x S + ∂φ/∂p,  x(t0) = x0,  S(t0) = 0,

for a batch of parameter vectors, with an explicit Runge–Kutta pair (DOP853 by default,
Dormand–Prince 5(4) as an option; :mod:`sts_core.tableaux`), steps that land exactly on the output
times, and **per-sample step control**: each sample takes its own steps, its error alone deciding them,
so that its cost is its own and its trajectory a function of its parameters (and the tolerances) alone,
whichever batch, chunk, worker or thread integrates it.

Stiffness: the STS closed loop has eigenvalues of 175–430 1/s over most of the horizon and about
1.3e5 1/s in the last millisecond (the terminal layer of the LQR gain). An explicit method is
accurate there provided its step stays below its stability limit (a few units over |λ|); the error
control enforces that by itself, costing some tens of extra steps in the last millisecond, and the
gain K_LQR(t) is evaluated exactly (dense Riccati solution), never interpolated on a coarse grid.

A sample that fails (non-finite values, or an error that stays above tolerance while the step size
has collapsed) is frozen and recorded in ``status``; the others go on (diffrax's `Solution.result`).

A system that gives its batch right-hand sides as C callbacks (``compiled_stages``, see
:data:`STAGE_RHS`) has every stage of a step, the new state and the error norms computed in one
compiled call; with its schedule as a C callback too (``compiled_schedule``, :data:`SCHEDULE`) each
sample's whole integration runs compiled (threaded over the samples of a large batch), and nothing of
it is left in Python: SAMPLE_BLOCK samples in flight side by side, each attempting its own step on every
pass, so that each stage's right-hand side is one call over them all. The operations on each sample and
their order are those of the stage-by-stage step, so the results are the same bits.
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
    """out[r] = Y[r] + h Σ_{j<n_stages} coeffs[j] K[j, r] for lo <= r < hi, each entry summed in the order of j
    (from 0, the zero weights skipped, Y last); K is (stages, n, width). A stage at a time over the rows' entries:
    the inner loop runs along a row, and vectorises."""
    width = Y.shape[1]
    for r in range(lo, hi):
        for c in range(width):
            out[r, c] = 0.0
    for j in range(n_stages):
        w = h * coeffs[j]
        if w != 0.0:
            for r in range(lo, hi):
                for c in range(width):
                    out[r, c] += w * K[j, r, c]
    for r in range(lo, hi):
        for c in range(width):
            out[r, c] += Y[r, c]


@njit(cache=True)
def _error_norm_rows(lo, hi, Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    """Error norm of samples lo..hi-1 (RMS over their first n_c components, scaled by atol + rtol max(|Y|,
    |Y_new|)); DOP853's combined 5th/3rd-order estimate when use_e3; inf where non-finite. Each component's
    estimates err5, err3 summed over the stages in their order."""
    for i in range(lo, hi):
        s5 = 0.0
        s3 = 0.0
        for c in range(n_c):
            err5 = 0.0
            err3 = 0.0
            for j in range(K.shape[0]):
                err5 += e5[j] * K[j, i, c]
            if use_e3:
                for j in range(K.shape[0]):
                    err3 += e3[j] * K[j, i, c]
            scale = atol + rtol * max(abs(Y[i, c]), abs(Y_new[i, c]))
            s5 += (err5 / scale) ** 2
            s3 += (err3 / scale) ** 2
        if use_e3:
            denom = s5 + 0.01 * s3
            norm = abs(h) * s5 / np.sqrt(denom * n_c) if denom > 0 else 0.0
        else:
            norm = abs(h) * np.sqrt(s5 / n_c)
        out[i] = norm if np.isfinite(norm) else np.inf


@njit(cache=True)
def _stage_state(Y, K, coeffs, n_stages, h, out):
    _stage_state_rows(0, Y.shape[0], Y, K, coeffs, n_stages, h, out)


@njit(cache=True)
def _error_norms(Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    _error_norm_rows(0, Y.shape[0], Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out)


# Below this batch size the samples of a compiled integration run on one thread: numba's OpenMP workers
# spin-wait on a loaded machine.
PARALLEL_MIN_BATCH = 64


# A system may give its batch right-hand sides as C callbacks, ``system.compiled_stages = (rhs,
# sensitivity_rhs)``: numba ``cfunc`` of STAGE_RHS (number of samples n; their states (n, width) and
# parameters (n, n_p); each sample's schedule row at its own stage time (n, row_width), the system's own
# layout; the output (n, width); all C-contiguous). The schedule rows come from a compiled schedule
# (below), from ``system.stage_schedule(times)``, or from ``system.schedule`` stacked.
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


@njit(cache=True)
def _attempt_serial(rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi, Y_new, err):
    _attempt_block(0, Y.shape[0], rhs, Y, K, P, table, a, b, n_s, h, e5, e3, use_e3, rtol, atol, n_c, first, Yi,
                   Y_new, err)


# A system that also gives its schedule as a C callback, ``system.compiled_schedule = (schedule, data,
# row_width)``: ``schedule`` a numba ``cfunc`` of SCHEDULE (number of times; the times; ``data``, the
# system's tables packed as one float64 array; the output rows (n, row_width)), the rows those of
# ``stage_schedule``, has its whole integration run compiled (:func:`_step_samples`): the Python loop,
# step for step, without ~70 µs of Python per step (a sample takes ~800 steps).
SCHEDULE = types.void(types.int64, types.CPointer(types.float64), types.CPointer(types.float64),
                      types.CPointer(types.float64))

SAMPLE_BLOCK = 16  # samples a thread steps side by side, each with its own steps


@njit(cache=True)
def _step_samples(lo, hi, rhs, schedule, sched_data, row_width, Y0, P, t_eval, a, b, stage_times, e5, e3, use_e3,
                  n_s, exponent, rtol, atol, n_c, h0, h_min, max_steps, out, status, counts):
    """Samples lo..hi−1, each with its own step size: the step loop of the Python path (:func:`_integrate_python`)
    for each sample, the same operations in the same order. SAMPLE_BLOCK samples are in flight side by side: each
    pass, every one attempts a step of its own (its own h, its schedule at its own stage times) and each stage's
    right-hand side is one call for all of them, so that the samples' independent chains overlap in the processor
    (a right-hand side called on one sample took 1.8× as long); a sample that finishes gives its place to the next.
    ``Y0`` (n, width) the initial states, ``out`` (n, T, width) with its first time filled, ``status`` (n,) all
    SUCCESS; ``counts`` (n, 3) each sample's steps, rejected steps and right-hand sides."""
    width, n_p, T, B = Y0.shape[1], P.shape[1], t_eval.shape[0], SAMPLE_BLOCK
    sample = np.empty(B, dtype=np.int64)  # the sample in each place
    Y = np.empty((B, width))
    Pa = np.empty((B, n_p))
    K0 = np.empty((B, width))  # each place's f at its current point (first same as last: FSAL)
    t = np.empty(B)
    h = np.empty(B)
    h_step = np.empty(B)
    landing = np.zeros(B, dtype=np.bool_)
    fresh = np.zeros(B, dtype=np.bool_)
    i_next = np.empty(B, dtype=np.int64)
    retire = np.zeros(B, dtype=np.bool_)
    err = np.empty(B)
    K = np.empty((n_s + 1, B, width))  # stage j of the places in flight: K[j, :m], contiguous
    Yi = np.empty((B, width))
    Y_new = np.empty((B, width))
    # the schedule's rows at the distinct stage times after the first (DOP853's last two are both t + h): row[k] is
    # stage k's block of rows; stage 0's row, f at the current point, is needed only for a sample's first step
    row = np.zeros(n_s + 1, dtype=np.int64)
    c_rows = np.empty(n_s + 1)
    n_rows = 0
    for k in range(1, n_s + 1):
        row[k] = n_rows
        for j in range(n_rows):
            if c_rows[j] == stage_times[k]:
                row[k] = j
        if row[k] == n_rows:
            c_rows[n_rows] = stage_times[k]
            n_rows += 1
    flat = np.empty((n_rows, B, row_width))
    times = np.empty(n_rows * B)
    first_row = np.empty((1, row_width))
    m, nxt = 0, lo
    while True:
        while m < B and nxt < hi:  # the next samples take the free places
            sample[m] = nxt
            for c in range(width):
                Y[m, c] = Y0[nxt, c]
            for c in range(n_p):
                Pa[m, c] = P[nxt, c]
            t[m], h[m], i_next[m], fresh[m] = t_eval[0], h0, 1, True
            m += 1
            nxt += 1
        if m == 0:
            break
        for q in range(m):
            retire[q] = False
            i = sample[q]
            if counts[i, 0] + counts[i, 1] >= max_steps:
                status[i] = 3  # Status.MAX_STEPS
                retire[q] = True
        m = _compact(m, retire, sample, Y, Pa, K0, t, h, i_next, fresh)
        if m == 0:
            continue
        for q in range(m):
            t_next = t_eval[i_next[q]]
            # a step within a sliver of the output time lands on it; the sliver is at most 1e-3 of the step, or a
            # step rejected just short of a switch at the output time would be stretched back to the rejected size
            landing[q] = t[q] + h[q] >= t_next - min(1e-12 * max(1.0, abs(t_next)), 1e-3 * h[q])
            h_step[q] = t_next - t[q] if landing[q] else h[q]
            for j in range(n_rows):
                times[j * B + q] = t[q] + c_rows[j] * h_step[q]
        for q in range(m, B):  # free places (the last samples of the range): rows computed and left unread
            for j in range(n_rows):
                times[j * B + q] = times[j * B]
        schedule(n_rows * B, times.ctypes, sched_data.ctypes, flat.ctypes)
        for q in range(m):
            i = sample[q]
            if fresh[q]:
                schedule(1, t[q:q + 1].ctypes, sched_data.ctypes, first_row.ctypes)
                rhs(1, Y[q:q + 1].ctypes, Pa[q:q + 1].ctypes, first_row.ctypes, K[0, q:q + 1].ctypes)
                for c in range(width):  # kept: a rejected first step starts again from it
                    K0[q, c] = K[0, q, c]
                counts[i, 2] += 1
                fresh[q] = False
            else:
                for c in range(width):
                    K[0, q, c] = K0[q, c]
            counts[i, 2] += n_s
        Ym, Pm = Y[:m], Pa[:m]
        for s in range(1, n_s):
            _stage_state_steps(m, Ym, K, a[s], s, h_step, Yi)
            rhs(m, Yi.ctypes, Pm.ctypes, flat[row[s]].ctypes, K[s].ctypes)
        _stage_state_steps(m, Ym, K, b, n_s, h_step, Y_new)
        rhs(m, Y_new.ctypes, Pm.ctypes, flat[row[n_s]].ctypes, K[n_s].ctypes)
        for q in range(m):
            _error_norm_rows(q, q + 1, Ym, Y_new, K, e5, e3, use_e3, h_step[q], rtol, atol, n_c, err)
        for q in range(m):
            i = sample[q]
            ok = np.isfinite(err[q])
            for c in range(width):
                if not np.isfinite(K[n_s, q, c]):
                    ok = False
            if not ok:
                status[i] = 1  # Status.NONFINITE
                retire[q] = True
            elif err[q] <= 1.0:
                t[q] += h_step[q]
                for c in range(width):
                    Y[q, c] = Y_new[q, c]
                    K0[q, c] = K[n_s, q, c]
                counts[i, 0] += 1
                factor = min(10.0, 0.9 * err[q] ** exponent) if err[q] > 0 else 10.0
                if landing[q]:
                    for c in range(width):
                        out[i, i_next[q], c] = Y[q, c]
                    i_next[q] += 1
                    h[q] = max(h[q], h_step[q] * factor)  # a step shortened to land does not shrink the next
                    if i_next[q] >= T:
                        retire[q] = True
                else:
                    h[q] = h_step[q] * factor
            else:
                counts[i, 1] += 1
                h[q] = h_step[q] * max(0.2, 0.9 * err[q] ** exponent)
                if h[q] < h_min:  # the sample cannot meet the tolerance
                    status[i] = 2  # Status.STEP_SIZE_COLLAPSE
                    retire[q] = True
        m = _compact(m, retire, sample, Y, Pa, K0, t, h, i_next, fresh)


@njit(cache=True, inline="always")
def _stage_state_steps(m, Y, K, coeffs, n_stages, h, out):
    """out[q] = Y[q] + h[q] Σ_j coeffs[j] K[j, q] for the m places, each with its own step size: the operations of
    :func:`_stage_state_rows` on each row (each entry summed in the order of j, the zero weights skipped, Y last)."""
    width = Y.shape[1]
    for q in range(m):
        for c in range(width):
            out[q, c] = 0.0
    for j in range(n_stages):
        if coeffs[j] != 0.0:
            for q in range(m):
                w = h[q] * coeffs[j]
                for c in range(width):
                    out[q, c] += w * K[j, q, c]
    for q in range(m):
        for c in range(width):
            out[q, c] += Y[q, c]


@njit(cache=True, inline="always")
def _compact(m, retire, sample, Y, Pa, K0, t, h, i_next, fresh):
    """The places still in flight moved to the front, in their order; returns their number."""
    k = 0
    for q in range(m):
        if not retire[q]:
            if k != q:
                sample[k], t[k], h[k], i_next[k], fresh[k] = sample[q], t[q], h[q], i_next[q], fresh[q]
                for c in range(Y.shape[1]):
                    Y[k, c] = Y[q, c]
                    K0[k, c] = K0[q, c]
                for c in range(Pa.shape[1]):
                    Pa[k, c] = Pa[q, c]
            k += 1
    for q in range(m):
        retire[q] = False
    return k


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
    """The compiled step loop (:func:`_each_serial` and :func:`_step_samples` in it) compiled, or loaded from
    numba's cache, through :func:`integrate` with stand-in callbacks: its machine code depends on the callbacks'
    signatures only, so a process can compile it apart from, and while another compiles, a system's callbacks
    (one sample: the one-thread path)."""
    integrate(_StandIn(), np.zeros((1, 1)), np.array([0.0, 1e-3]), sensitivities=False)



PARALLEL_GROUP = 4 * SAMPLE_BLOCK  # samples per task of a threaded integration


@njit(cache=True)
def _each_serial(rhs, schedule, sched_data, row_width, Y0, P, t_eval, a, b, stage_times, e5, e3, use_e3, n_s,
                 exponent, rtol, atol, n_c, h, h_min, max_steps, out, status, counts):
    """Every sample of the batch with its own steps, on one thread (a worker's task)."""
    _step_samples(0, Y0.shape[0], rhs, schedule, sched_data, row_width, Y0, P, t_eval, a, b, stage_times, e5, e3,
                  use_e3, n_s, exponent, rtol, atol, n_c, h, h_min, max_steps, out, status, counts)


@njit(parallel=True, cache=True)
def _each_parallel(rhs, schedule, sched_data, row_width, Y0, P, t_eval, a, b, stage_times, e5, e3, use_e3, n_s,
                   exponent, rtol, atol, n_c, h, h_min, max_steps, out, status, counts):
    """Every sample of the batch with its own steps, groups of PARALLEL_GROUP spread over numba's threads (an
    in-process batch): the same results as one thread, since no sample depends on another."""
    n = Y0.shape[0]
    for j in prange((n + PARALLEL_GROUP - 1) // PARALLEL_GROUP):
        _step_samples(j * PARALLEL_GROUP, min(n, (j + 1) * PARALLEL_GROUP), rhs, schedule, sched_data, row_width, Y0,
                      P, t_eval, a, b, stage_times, e5, e3, use_e3, n_s, exponent, rtol, atol, n_c, h, h_min,
                      max_steps, out, status, counts)


@dataclass(frozen=True)
class Solution:
    """x (n, T, n_x); S_x (n, T, n_x, n_p) or None; status (n,) of :class:`Status` codes; the steps, rejected
    steps and right-hand sides of the batch (summed over its samples), and ``steps`` (n,) each sample's."""

    t: np.ndarray
    x: np.ndarray
    S_x: np.ndarray | None
    status: np.ndarray
    n_steps: int
    n_rejected: int
    n_rhs: int
    steps: np.ndarray | None = None


def _stage(system, sched, Y, p, n_x, n_p, sensitivities):
    if not sensitivities:
        return system.rhs(sched, Y, p)
    if hasattr(system, "sensitivity_rhs"):  # a fused kernel, when the system has one
        return system.sensitivity_rhs(sched, Y, p)
    value, jx, jp = system.rhs_and_jacobians(sched, Y[:, :n_x], p)
    S = Y[:, n_x:].reshape(-1, n_x, n_p)
    return np.concatenate([value, (jx @ S + jp).reshape(len(Y), -1)], axis=1)


def _solution(t_eval, out, n_x, n_p, sensitivities, status, counts) -> Solution:
    """x and S_x from the stacked outputs; a failed sample keeps the outputs it reached before failing
    (the rest stay NaN); ``counts`` (n, 3) each sample's steps, rejected steps and right-hand sides."""
    S_x = out[..., n_x:].reshape(len(out), t_eval.size, n_x, n_p) if sensitivities else None
    total = counts.sum(axis=0)
    return Solution(t_eval, out[..., :n_x], S_x, status, int(total[0]), int(total[1]), int(total[2]), counts[:, 0])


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

    ``t_eval[0]`` is t0, where x = system.x0 and S = 0 (x = x0(p) and S = ∂x0/∂p for a system with
    ``initial_state(p)``, an uncertain initial state) unless ``y0`` (n, n_x [+ n_x·n_p]) gives the
    initial [x, vec(S)] of each sample (S row-major). The tolerances, |error| ≤ atol + rtol·|value| in the
    RMS norm of each sample, apply to the components of x (``error_control="state"``) or of x and S
    (``"all"``). With "state", S is integrated on the steps that x's error chose: it is then the
    derivative of the computed x with respect to p (internal numerical differentiation, Bock 1981)
    rather than a separately controlled solution; on the STS closed loop it halves the cost of a
    sensitivity integration (808 steps for 50 samples, against 1,082 and 157 rejected with "all") and its
    over-approximations stay within 1.3e-7 of their width of the independent path (5.3e-8 with "all";
    `workflow.accuracy`). Each sample takes its own steps (``max_steps`` is each sample's budget), so its
    result is the same in any batch. ``progress(k)`` is called with the number of samples done.
    """
    # a writable C copy: a read-only p (a box's nominal, say) would be another signature, compiled again
    p = np.array(p, dtype=float, ndmin=2, order="C")
    t_eval = np.array(t_eval, dtype=float, order="C")
    if t_eval.ndim != 1 or t_eval.size < 2 or np.any(np.diff(t_eval) <= 0) or not np.all(np.isfinite(t_eval)):
        raise ValueError("t_eval: output times must be a finite, strictly increasing 1-D grid of at least 2 points")
    if not (0 < rtol < 1 and atol > 0):
        raise ValueError(f"rtol/atol: need 0 < rtol < 1 and atol > 0, got rtol={rtol}, atol={atol}")
    if method not in TABLEAUX:
        raise ValueError(f"method: expected one of {sorted(TABLEAUX)}, got {method!r}")
    if error_control not in ERROR_CONTROL:
        raise ValueError(f"error_control: expected one of {list(ERROR_CONTROL)}, got {error_control!r}")
    tab: Tableau = TABLEAUX[method]
    n, n_x, n_p = len(p), system.n_x, system.n_p
    if p.shape[1] != n_p:
        raise ValueError(f"p: expected parameter vectors of length {n_p}, got shape {p.shape}")
    width = n_x + (n_x * n_p if sensitivities else 0)
    step = _Step(tab, rtol, atol, n_x if error_control == "state" else width, float(first_step),
                 1e-14 * max(1.0, abs(t_eval[-1])), int(max_steps))
    out = np.full((n, t_eval.size, width), np.nan)
    status = np.full(n, Status.SUCCESS, dtype=np.int8)
    counts = np.zeros((n, 3), dtype=np.int64)  # each sample's steps, rejected steps, right-hand sides

    Y0 = np.zeros((n, width))
    initial = getattr(system, "initial_state", None)
    if initial is not None and y0 is None:  # x(t0) = x0(p) and S(t0) = ∂x0/∂p
        x0, S0 = initial(p)
        Y0[:, :n_x] = x0
        if sensitivities:
            Y0[:, n_x:] = S0.reshape(n, -1)
    else:
        Y0[:, :n_x] = system.x0
    if y0 is not None:
        Y0[...] = np.broadcast_to(np.asarray(y0, dtype=float), Y0.shape)
    out[:, 0] = Y0
    compiled = getattr(system, "compiled_stages", None)
    rhs_c = None if compiled is None else compiled[1 if sensitivities else 0]
    compiled_schedule = getattr(system, "compiled_schedule", None)
    if rhs_c is not None and compiled_schedule is not None and progress is None:
        schedule_c, data, row_width = compiled_schedule
        each = _each_parallel if n >= PARALLEL_MIN_BATCH and numba.get_num_threads() > 1 else _each_serial
        each(rhs_c, schedule_c, np.ascontiguousarray(data, dtype=float), int(row_width), Y0, p, t_eval, step.a, tab.b,
             step.stage_times, tab.e5, step.e3, tab.e3 is not None, tab.stages, step.exponent, rtol, atol, step.n_c,
             step.first, step.h_min, step.max_steps, out, status, counts)
        return _solution(t_eval, out, n_x, n_p, sensitivities, status, counts)
    _integrate_python(system, rhs_c, step, Y0, p, t_eval, n_x, n_p, sensitivities, out, status, counts)
    if progress is not None:
        progress(n)
    return _solution(t_eval, out, n_x, n_p, sensitivities, status, counts)


@dataclass(frozen=True, eq=False)
class _Step:
    """The step control of one integration: the tableau's arrays, the tolerances, the components of the error
    norm, the first step, the step size below which a sample fails, each sample's step budget."""

    tab: Tableau
    rtol: float
    atol: float
    n_c: int
    first: float
    h_min: float
    max_steps: int

    @property
    def a(self) -> np.ndarray:
        return np.ascontiguousarray(self.tab.a)

    @property
    def stage_times(self) -> np.ndarray:
        return np.append(self.tab.c, 1.0)

    @property
    def e3(self) -> np.ndarray:
        return self.tab.e3 if self.tab.e3 is not None else np.zeros_like(self.tab.e5)

    @property
    def exponent(self) -> float:
        return -1.0 / self.tab.order


@njit(cache=True)
def _stage_state_each(Y, K, coeffs, n_stages, h, out):
    """:func:`_stage_state_rows` with a step size per row, h (n,): the same operations on each entry."""
    for r in range(Y.shape[0]):
        for c in range(Y.shape[1]):
            out[r, c] = 0.0
    for j in range(n_stages):
        for r in range(Y.shape[0]):
            w = h[r] * coeffs[j]
            if w != 0.0:
                for c in range(Y.shape[1]):
                    out[r, c] += w * K[j, r, c]
    for r in range(Y.shape[0]):
        for c in range(Y.shape[1]):
            out[r, c] += Y[r, c]


@njit(cache=True)
def _error_norms_each(Y, Y_new, K, e5, e3, use_e3, h, rtol, atol, n_c, out):
    """:func:`_error_norm_rows` with a step size per row, h (n,)."""
    for r in range(Y.shape[0]):
        _error_norm_rows(r, r + 1, Y, Y_new, K, e5, e3, use_e3, h[r], rtol, atol, n_c, out)


def _integrate_python(system, rhs_c, step: _Step, Y: np.ndarray, P: np.ndarray, t_eval: np.ndarray, n_x: int,
                      n_p: int, sensitivities: bool, out: np.ndarray, status: np.ndarray, counts: np.ndarray) -> None:
    """The step loop in Python, every sample with its own step size, the samples vectorised: each pass, every
    sample still going attempts one step of its own (its schedule at its own stage times), so a sample's
    result is that of the one-sample loop; with compiled stages but a schedule in Python (``rhs_c``), one sample
    at a time. Writes ``out``, ``status`` and ``counts`` (n, 3)."""
    if rhs_c is not None:
        for i in range(len(Y)):
            counts[i] = _compiled_step_loop(system, rhs_c, step, Y[i:i + 1].copy(), P[i:i + 1].copy(), t_eval,
                                            out[i:i + 1], status[i:i + 1])
        return
    tab = step.tab
    n_s, stage_times, e3, exponent = tab.stages, step.stage_times, step.e3, step.exponent
    T = t_eval.size
    idx = np.arange(len(Y))
    t = np.full(len(Y), float(t_eval[0]))
    h = np.full(len(Y), step.first)
    i_next = np.ones(len(Y), dtype=np.int64)
    Y, P = Y.copy(), P.copy()
    K = np.empty((n_s + 1, len(Y), Y.shape[1]))
    sched = system.schedule(t)
    K[0] = _stage(system, sched, Y, P, n_x, n_p, sensitivities)
    counts[:, 2] += 1
    while idx.size:
        over = counts[idx, 0] + counts[idx, 1] >= step.max_steps
        if over.any():
            status[idx[over]] = Status.MAX_STEPS
            idx, t, h, i_next, Y, P = (a[~over] for a in (idx, t, h, i_next, Y, P))
            K = np.ascontiguousarray(K[:, ~over])
            if not idx.size:
                break
        t_next = t_eval[i_next]
        landing = t + h >= t_next - np.minimum(1e-12 * np.maximum(1.0, np.abs(t_next)), 1e-3 * h)
        h_step = np.where(landing, t_next - t, h)
        sched = system.schedule(t[None, :] + stage_times[:, None] * h_step[None, :])  # (n_s + 1, m, ...)
        Yi = np.empty_like(Y)
        for i in range(1, n_s):
            _stage_state_each(Y, K, tab.a[i], i, h_step, Yi)
            K[i] = _stage(system, tuple(s[i] for s in sched), Yi, P, n_x, n_p, sensitivities)
        Y_new = np.empty_like(Y)
        _stage_state_each(Y, K, tab.b, n_s, h_step, Y_new)
        K[n_s] = _stage(system, tuple(s[n_s] for s in sched), Y_new, P, n_x, n_p, sensitivities)
        counts[idx, 2] += n_s
        err = np.empty(idx.size)
        _error_norms_each(Y, Y_new, K, tab.e5, e3, tab.e3 is not None, h_step, step.rtol, step.atol, step.n_c, err)
        ok = np.isfinite(err) & np.all(np.isfinite(K[n_s]), axis=1)
        status[idx[~ok]] = Status.NONFINITE
        accept = ok & (err <= 1.0)
        with np.errstate(divide="ignore"):
            factor = np.where(err > 0, np.minimum(10.0, 0.9 * err ** exponent), 10.0)
            shrink = np.maximum(0.2, 0.9 * err ** exponent)
        t = np.where(accept, t + h_step, t)
        Y[accept], K[0, accept] = Y_new[accept], K[n_s, accept]
        counts[idx[accept], 0] += 1
        landed = accept & landing
        out[idx[landed], i_next[landed]] = Y[landed]
        i_next = i_next + landed
        h = np.where(landed, np.maximum(h, h_step * factor), np.where(accept, h_step * factor, h))
        reject = ok & ~accept
        counts[idx[reject], 1] += 1
        h = np.where(reject, h_step * shrink, h)
        collapsed = reject & (h < step.h_min)  # the sample cannot meet the tolerance
        status[idx[collapsed]] = Status.STEP_SIZE_COLLAPSE
        keep = ok & ~collapsed & (i_next < T)
        idx, t, h, i_next, Y, P = (a[keep] for a in (idx, t, h, i_next, Y, P))
        K = np.ascontiguousarray(K[:, keep])


def _compiled_step_loop(system, rhs_c, step: _Step, Ya: np.ndarray, pa: np.ndarray, t_eval: np.ndarray,
                        out: np.ndarray, status: np.ndarray) -> tuple[int, int, int]:
    """One sample's step loop in Python around the compiled step (:func:`_attempt_serial`: the stages as C
    callbacks), the schedule from Python (``system.stage_schedule`` or ``system.schedule``); returns its counts."""
    tab = step.tab
    n_s, stage_times, e3, exponent, a_rows = tab.stages, step.stage_times, step.e3, step.exponent, step.a
    K = np.empty((n_s + 1, 1, Ya.shape[1]))
    stage_schedule = getattr(system, "stage_schedule", None)
    t, h = float(t_eval[0]), step.first
    n_steps = n_rejected = n_rhs = 0
    have_k1 = False
    i_next = 1
    while i_next < t_eval.size:
        if n_steps + n_rejected >= step.max_steps:
            status[0] = Status.MAX_STEPS
            break
        t_next = t_eval[i_next]
        landing = t + h >= t_next - min(1e-12 * max(1.0, abs(t_next)), 1e-3 * h)
        h_step = t_next - t if landing else h
        flat = (stage_schedule(t + stage_times * h_step) if stage_schedule is not None else
                np.concatenate([np.ascontiguousarray(s, dtype=float).reshape(n_s + 1, -1)
                                for s in system.schedule(t + stage_times * h_step)], axis=1))
        Yi, Y_new, err = np.empty_like(Ya), np.empty_like(Ya), np.empty(1)
        _attempt_serial(rhs_c, Ya, K, pa, flat, a_rows, tab.b, n_s, h_step, tab.e5, e3, tab.e3 is not None,
                        step.rtol, step.atol, step.n_c, not have_k1, Yi, Y_new, err)
        n_rhs += n_s + (not have_k1)
        have_k1 = True
        if not (np.isfinite(err[0]) and np.all(np.isfinite(K[n_s]))):
            status[0] = Status.NONFINITE
            break
        if err[0] <= 1.0:
            t += h_step
            Ya = Y_new
            K[0] = K[n_s]
            n_steps += 1
            factor = min(10.0, 0.9 * err[0] ** exponent) if err[0] > 0 else 10.0
            if landing:
                out[0, i_next] = Ya[0]
                i_next += 1
                h = max(h, h_step * factor)  # a step shortened to land does not shrink the next
            else:
                h = h_step * factor
            continue
        n_rejected += 1
        h = h_step * max(0.2, 0.9 * err[0] ** exponent)
        if h < step.h_min:
            status[0] = Status.STEP_SIZE_COLLAPSE
            break
    return n_steps, n_rejected, n_rhs
