"""The schedule of a model's closed loop: rows [t, s..., d...] at the stage times, the tabulated signals
interpolated (linearly, as the STS plug-in interpolates a tabulated gain; a signal with slopes by its cubic
Hermite interpolant, :mod:`sts_core.hermite`), then the design variables' values (constants), one compiled
function for every model: the compiled integrator's C callback (:data:`sts_core.sensitivity.SCHEDULE`) and the
NumPy path read the same rows, so both integrate the same numbers."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import carray, cfunc, njit

from ..hermite import coefficients, interval_index
from ..sensitivity import SCHEDULE
from .declarations import Signal


def _cubic(s: Signal) -> np.ndarray:
    """The signal's polynomial on each interval in s = (t − t_i)/h ∈ [0, 1], (n − 1, 4, width): a line
    [v_i, v_{i+1} − v_i, 0, 0] (the same numbers as v_i + s (v_{i+1} − v_i)), or the Hermite cubic."""
    v = s.values.reshape(len(s.t), -1)
    if s.slopes is None:
        out = np.zeros((len(s.t) - 1, 4, v.shape[1]))
        out[:, 0], out[:, 1] = v[:-1], v[1:] - v[:-1]
        return out
    d = s.slopes.reshape(len(s.t), -1)
    return coefficients(np.diff(s.t), v[:-1], v[1:], d[:-1], d[1:])


def pack(signals: tuple[Signal, ...], constants=()) -> np.ndarray:
    """The signals and the constants as one float64 array: [length, count, then per signal: n, width, t (n),
    its cubics ((n − 1)×4×width), then the number of constants and the constants]."""
    parts = [np.array([len(signals)], dtype=float)]
    for s in signals:
        parts += [np.array([len(s.t), s.width], dtype=float), s.t, _cubic(s).ravel()]
    constants = np.asarray(constants, dtype=float).ravel()
    parts += [np.array([constants.size], dtype=float), constants]
    body = np.concatenate(parts)
    return np.concatenate([[1.0 + body.size], body])


def row_width(signals: tuple[Signal, ...], n_constants: int = 0) -> int:
    return 1 + sum(s.width for s in signals) + n_constants


@njit(cache=True)
def rows(ts, data, out):
    """out[k] = [ts[k], the signals at ts[k]] (each interval's polynomial by Horner; extrapolated beyond)."""
    count = int(data[1])
    guess = np.zeros(max(count, 1), dtype=np.int64)  # each signal's interval at the previous time
    for k in range(ts.shape[0]):
        out[k, 0] = ts[k]
        o, col = 2, 1
        for g in range(count):
            n, w = int(data[o]), int(data[o + 1])
            t = data[o + 2:o + 2 + n]
            c = data[o + 2 + n:o + 2 + n + 4 * (n - 1) * w]
            i = interval_index(t, ts[k], guess[g])
            guess[g] = i
            a = (ts[k] - t[i]) / (t[i + 1] - t[i])
            b = 4 * w * i
            for j in range(w):
                out[k, col + j] = c[b + j] + a * (c[b + w + j] + a * (c[b + 2 * w + j] + a * c[b + 3 * w + j]))
            o += 2 + n + 4 * (n - 1) * w
            col += w
        for j in range(int(data[o])):
            out[k, col + j] = data[o + 1 + j]


def _schedule(n, times, data, out):
    length = int(carray(data, (1,))[0])
    d = carray(data, (length,))
    rows(carray(times, (n,)), d, carray(out, (n, int(out_width(d)))))


@njit(cache=True)
def out_width(data):
    count, o, width = int(data[1]), 2, 1
    for _ in range(count):
        n, w = int(data[o]), int(data[o + 1])
        width += w
        o += 2 + n + 4 * (n - 1) * w
    return width + int(data[o])


@lru_cache(maxsize=None)
def callback():
    """The schedule as a C callback of :data:`sts_core.sensitivity.SCHEDULE`, compiled (or loaded from numba's
    cache) when first taken."""
    return cfunc(SCHEDULE, cache=True)(_schedule)
