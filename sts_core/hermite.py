"""A time-dependent schedule tabulated for the integrator: piecewise cubic Hermite interpolation of values
and one-sided derivatives at the ends of every interval, evaluated compiled.

Each sample steps on its own (:mod:`sts_core.sensitivity`), so a system's schedule (the STS system's x̂(t),
û(t) and the LQR gain K(t), an exact evaluation of which costs several hundred operations) is evaluated at
every stage of every sample's steps: tabulated, a row costs a bisection and three multiply-adds a column. On
an interval of length h the error of the cubic is at most h⁴/384 max|v''''| of a smooth piece; the caller
places the nodes where its pieces begin and end (knots, switches) and where it varies fast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


def coefficients(h: np.ndarray, v0: np.ndarray, v1: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """The cubic on each interval in its local variable s = (t − t_k)/h ∈ [0, 1], (m, 4, w): from the values at
    both ends (v0, v1 (m, w)) and the derivatives in t there (d0, d1: one-sided, the interval's own)."""
    h = np.asarray(h, dtype=float)[:, None]
    c0, c1 = v0, h * d0
    c2 = 3.0 * (v1 - v0) - h * (2.0 * d0 + d1)
    c3 = 2.0 * (v0 - v1) + h * (d0 + d1)
    return np.stack([c0, c1, c2, c3], axis=1)


@dataclass(frozen=True, eq=False)
class HermiteTable:
    """Nodes (m + 1,) and the cubic's coefficients on each interval (m, 4, w); ``rows(t)`` (n, w)."""

    nodes: np.ndarray
    coef: np.ndarray

    @property
    def width(self) -> int:
        return self.coef.shape[2]

    def rows(self, t: np.ndarray) -> np.ndarray:
        """The rows at the times t (any shape, flattened): (t.size, w)."""
        t = np.ascontiguousarray(np.ravel(t), dtype=float)
        out = np.empty((t.size, self.width))
        hermite_rows(t, self.nodes, self.coef, out)
        return out

    def packed(self) -> np.ndarray:
        """[m, w, nodes, coefficients] as one float64 array (what :func:`packed_rows` reads)."""
        m, _, w = self.coef.shape
        return np.concatenate([[float(m), float(w)], self.nodes, self.coef.ravel()])


@njit(cache=True, inline="always")
def interval_index(nodes, t, guess=0):
    """k with nodes[k] <= t < nodes[k + 1], clamped to the first and last interval (extrapolating): galloping from
    the interval ``guess`` (the previous time's: a step's stage times and a block's samples lie close), then
    bisection; the same k from any guess."""
    last = nodes.shape[0] - 2
    if nodes[guess] <= t:
        lo, step = guess, 1
        while lo + step <= last and nodes[lo + step] <= t:
            lo += step
            step *= 2
        hi = min(lo + step - 1, last)
    else:
        hi, step = guess - 1, 1
        lo = max(hi, 0)
        while lo > 0 and nodes[lo] > t:
            hi = lo - 1
            lo = max(0, lo - step)
            step *= 2
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if nodes[mid] <= t:
            lo = mid
        else:
            hi = mid - 1
    return lo


@njit(cache=True)
def hermite_rows(ts, nodes, coef, out):
    """out[k] = the table's row at ts[k]: the interval's cubic in s = (t − t_i)/h, by Horner."""
    w = coef.shape[2]
    i = 0
    for k in range(ts.shape[0]):
        i = interval_index(nodes, ts[k], i)
        s = (ts[k] - nodes[i]) / (nodes[i + 1] - nodes[i])
        for j in range(w):
            out[k, j] = coef[i, 0, j] + s * (coef[i, 1, j] + s * (coef[i, 2, j] + s * coef[i, 3, j]))


@njit(cache=True)
def packed_rows(ts, data, offset, out):
    """:func:`hermite_rows` of the table packed at ``data[offset:]`` (:meth:`HermiteTable.packed`)."""
    m, w = int(data[offset]), int(data[offset + 1])
    nodes = data[offset + 2:offset + 3 + m]
    coef = data[offset + 3 + m:offset + 3 + m + 4 * m * w].reshape((m, 4, w))
    hermite_rows(ts, nodes, coef, out)
