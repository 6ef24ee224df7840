"""Validation of over-approximations against Monte Carlo trajectories (the paper's P_s check).

Given values V (n, T, n_out) of Φ (or Ψ^y, Ψ^u) for a second set of parameters and bounds
[r̲(t), r̄(t)] (T, n_out): the fraction of (sample, time, component) points inside, the worst violation,
and how conservative the bounds are (width of [r̲, r̄] over the width of the Monte Carlo hull).
A sample with any NaN (a failed integration) is excluded and counted, never silently dropped.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class Containment:
    """Result of :func:`containment`; every fraction is over the valid (non-failed) samples.

    fraction_inside: over all (sample, time, component) points; fraction_inside_per_component (n_out,);
    fraction_inside_per_time (T,); trajectories_inside: fraction of samples inside at every (t, i);
    worst_excess: the largest distance outside [r̲ − tol, r̄ + tol] (0 if none), worst_excess_relative:
    the largest such distance over the bound width r̄ − r̲ at that point (inf for a zero width), each
    with its (sample, time, component) index (sample index into V, failed rows included) or None;
    width_ratio_median/max (n_out,): (r̄ − r̲)/(hull width) over times with a positive hull width
    (NaN if there is none).
    """

    n_samples: int
    n_failed: int
    failed_samples: np.ndarray
    n_points: int
    n_outside: int
    fraction_inside: float
    fraction_inside_per_component: np.ndarray
    fraction_inside_per_time: np.ndarray
    trajectories_inside: float
    worst_excess: float
    worst_excess_index: tuple[int, int, int] | None
    worst_excess_relative: float
    worst_excess_relative_index: tuple[int, int, int] | None
    width_ratio_median: np.ndarray
    width_ratio_max: np.ndarray
    rtol: float
    atol: float = 0.0
    names: tuple[str, ...] | None = None

    @property
    def all_inside(self) -> bool:
        return self.n_outside == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (per-time fractions left out; NaN/inf as None)."""
        def num(v):
            v = float(v)
            return v if np.isfinite(v) else None

        def per(values):
            vals = [num(v) for v in values]
            return dict(zip(self.names, vals)) if self.names else vals

        return {
            "n_samples": self.n_samples, "n_failed": self.n_failed,
            "failed_samples": [int(k) for k in self.failed_samples],
            "n_points": self.n_points, "n_outside": self.n_outside,
            "fraction_inside": num(self.fraction_inside),
            "fraction_inside_per_component": per(self.fraction_inside_per_component),
            "trajectories_inside": num(self.trajectories_inside),
            "worst_excess": num(self.worst_excess),
            "worst_excess_index": list(self.worst_excess_index) if self.worst_excess_index else None,
            "worst_excess_relative": num(self.worst_excess_relative),
            "worst_excess_relative_index": (list(self.worst_excess_relative_index)
                                            if self.worst_excess_relative_index else None),
            "width_ratio_median": per(self.width_ratio_median),
            "width_ratio_max": per(self.width_ratio_max),
            "rtol": self.rtol, "atol": self.atol,
        }


def tolerance(lower: np.ndarray, upper: np.ndarray, rtol: float, atol: float) -> np.ndarray:
    """tol = atol + rtol·max(|r̲|, |r̄|): how far outside a point may lie and still count as inside
    (the integration error of the trajectories, not a widening of the bounds)."""
    if not (rtol >= 0 and np.isfinite(rtol)):
        raise ValueError(f"rtol: must be a finite non-negative number, got {rtol}")
    if not (atol >= 0 and np.isfinite(atol)):
        raise ValueError(f"atol: must be a finite non-negative number, got {atol}")
    return atol + rtol * np.maximum(np.abs(lower), np.abs(upper))


def _limits(lower: np.ndarray, upper: np.ndarray, tol: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r̄ + tol, r̲ − tol and the width r̄ − r̲, (T, n_out) each: what :func:`excess` and the compiled passes
    compare values with, computed once per set of bounds, not per sample."""
    return upper + tol, lower - tol, upper - lower


def excess(V: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """How far each value lies beyond [r̲ − tol, r̄ + tol]: positive outside, NaN for a NaN value (the
    compiled passes use :func:`_beyond`, the same operations on one value)."""
    hi, lo, _ = _limits(lower, upper, tol)
    return np.fmax(V - hi, lo - V)


@njit(cache=True)
def _beyond(v, hi, lo):
    """:func:`excess` of one value v against hi = r̄ + tol and lo = r̲ − tol (NaN for a NaN value)."""
    above, below = v - hi, lo - v
    return above if above > below else below  # np.fmax of the two: both are NaN when v is


def containment(V: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, rtol: float = 0.0, atol: float = 0.0,
                names: Sequence[str] | None = None) -> Containment:
    """Check Monte Carlo values V (n, T, n_out) against bounds lower/upper (T, n_out).

    A point counts as inside when r̲ − tol ≤ v ≤ r̄ + tol with :func:`tolerance` (default 0: exact
    comparison). Samples with any non-finite value are failed: excluded and counted.
    """
    acc = ContainmentAccumulator(lower, upper, rtol=rtol, atol=atol, names=names)
    acc.add(V)
    return acc.result()


class ContainmentAccumulator:
    """:func:`containment` over V given block by block along the sample axis (out of core): memory is
    one block plus O(T·n_out), and the result equals that of the whole array at once."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, *, rtol: float = 0.0, atol: float = 0.0,
                 names: Sequence[str] | None = None) -> None:
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        if lower.ndim != 2 or upper.shape != lower.shape:
            raise ValueError(f"containment: expected bounds (T, n_out), got {lower.shape}, {upper.shape}")
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ValueError("containment: bounds must be finite")
        if names is not None and len(names) != lower.shape[1]:
            raise ValueError(f"names: expected {lower.shape[1]} component names, got {len(names)}")
        self.tol = tolerance(lower, upper, rtol, atol)
        self.lower, self.upper, self.rtol, self.atol, self.names = lower, upper, float(rtol), float(atol), names
        self._limits = _limits(lower, upper, self.tol)
        T, n_out = lower.shape
        self.n = self.k = 0
        self.failed: list[np.ndarray] = []
        self.outside_samples: list[np.ndarray] = []  # indices of valid samples with a point outside
        self.outside_tc = np.zeros((T, n_out), dtype=np.int64)
        self.v_min = np.full((T, n_out), np.inf)
        self.v_max = np.full((T, n_out), -np.inf)
        self.worst = (0.0, None)
        self.worst_rel = (0.0, None)

    def add(self, V: np.ndarray, start: int | None = None) -> None:
        """The next block V (m, T, n_out); ``start``: its first sample's index (default: after the last)."""
        V = np.asarray(V, dtype=float)
        if V.ndim != 3 or V.shape[1:] != self.lower.shape:
            raise ValueError(f"containment: expected V (n, T, n_out) and bounds (T, n_out), got {V.shape}, "
                             f"{self.lower.shape}, {self.upper.shape}")
        start = self.n if start is None else start
        self.n = max(self.n, start + len(V))
        failed = ~np.all(np.isfinite(V), axis=(1, 2))
        idx = np.flatnonzero(~failed)
        self.failed.append(start + np.flatnonzero(failed))
        if not len(idx):
            return
        self.k += len(idx)
        leaving, worst, where, worst_rel, where_rel = _accumulate(
            np.ascontiguousarray(V if len(idx) == len(V) else V[idx]), *self._limits, self.outside_tc, self.v_min,
            self.v_max)
        self.outside_samples.append(start + idx[leaving])
        for attr, value, (s, t, i) in (("worst", worst, where), ("worst_rel", worst_rel, where_rel)):
            if value > getattr(self, attr)[0]:  # the block's first largest, if larger than the blocks' before
                setattr(self, attr, (float(value), (int(start + idx[s]), int(t), int(i))))

    def outside_sample_indices(self) -> np.ndarray:
        """Indices of the valid samples with at least one point outside the bounds."""
        return np.sort(np.concatenate(self.outside_samples)) if self.outside_samples else np.array([], dtype=int)

    def result(self) -> Containment:
        T, n_out = self.lower.shape
        k = self.k
        width = self.upper - self.lower
        hull = self.v_max - self.v_min if k else np.zeros((T, n_out))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(hull > 0, width / hull, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # components with no positive hull width: NaN
            ratio_median, ratio_max = np.nanmedian(ratio, axis=0), np.nanmax(ratio, axis=0)
        n_outside = int(self.outside_tc.sum())
        n_traj_out = len(self.outside_sample_indices())
        failed = np.sort(np.concatenate(self.failed)) if self.failed else np.array([], dtype=int)
        nan = float("nan")
        return Containment(
            n_samples=self.n, n_failed=len(failed), failed_samples=failed,
            n_points=k * T * n_out, n_outside=n_outside,
            fraction_inside=float(1.0 - n_outside / (k * T * n_out)) if k else nan,
            fraction_inside_per_component=1.0 - self.outside_tc.sum(axis=0) / (k * T) if k else np.full(n_out, nan),
            fraction_inside_per_time=1.0 - self.outside_tc.sum(axis=1) / (k * n_out) if k else np.full(T, nan),
            trajectories_inside=float(1.0 - n_traj_out / k) if k else nan,
            worst_excess=self.worst[0], worst_excess_index=self.worst[1],
            worst_excess_relative=self.worst_rel[0], worst_excess_relative_index=self.worst_rel[1],
            width_ratio_median=ratio_median, width_ratio_max=ratio_max, rtol=self.rtol, atol=self.atol,
            names=tuple(self.names) if self.names is not None else None,
        )


@dataclass(frozen=True, eq=False)
class Witnesses:
    """The trajectories of a set V (n, T, n_out) that leave bounds [r̲, r̄], one row each, located where
    each leaves most relative to the bound width (a zero width counts as infinitely far).

    index (k,) into V; t, component (k,); side (k,): +1 above r̄, −1 below r̲; excess (k,) beyond the
    tolerance, in the component's units; excess_relative (k,): excess over the width there.
    """

    index: np.ndarray
    t: np.ndarray
    component: np.ndarray
    side: np.ndarray
    excess: np.ndarray
    excess_relative: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @classmethod
    def empty(cls) -> "Witnesses":
        z = np.array([], dtype=np.int64)
        return cls(z, z, z, z.astype(np.int8), z.astype(float), z.astype(float))

    @classmethod
    def concatenate(cls, parts: Sequence["Witnesses"]) -> "Witnesses":
        parts = list(parts)
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(w, f.name) for w in parts]) for f in dataclasses.fields(cls)))

    def select(self, keep: np.ndarray) -> "Witnesses":
        return Witnesses(*(getattr(self, f.name)[keep] for f in dataclasses.fields(self)))

    def shifted(self, offset: int) -> "Witnesses":
        return dataclasses.replace(self, index=self.index + offset)


def witnesses(V: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, rtol: float = 0.0, atol: float = 0.0
              ) -> Witnesses:
    """Which trajectories of V (n, T, n_out) leave [r̲ − tol, r̄ + tol] (:func:`tolerance`), and where
    each leaves most. Non-finite (failed) samples are never witnesses: :func:`containment` counts them."""
    V = np.asarray(V, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if V.ndim != 3 or V.shape[1:] != lower.shape or lower.shape != upper.shape:
        raise ValueError(f"witnesses: expected V (n, T, n_out) and bounds (T, n_out), got {V.shape}, "
                         f"{lower.shape}, {upper.shape}")
    tol = tolerance(lower, upper, rtol, atol)
    rows, t, i, e, rel = _scan(np.ascontiguousarray(V), *_limits(lower, upper, tol))
    if not len(rows):
        return Witnesses.empty()
    side = np.where(V[rows, t, i] > upper[t, i], 1, -1).astype(np.int8)
    return Witnesses(rows, t, i, side, e, rel)


@njit(cache=True)
def _accumulate(V, hi, lo, width, outside_tc, v_min, v_max):
    """One pass over a block V (finite rows) for :meth:`ContainmentAccumulator.add`: adds the points beyond
    [lo, hi] (the :func:`excess` of each, > 0) to ``outside_tc`` and the block's values to the hull
    ``v_min``/``v_max`` (in place); returns which rows leave, and the largest excess and the largest
    excess over the width (a zero width: infinite), each at its first (row, t, i) in order (0 when none)."""
    n, T, m = V.shape
    leaving = np.zeros(n, dtype=np.bool_)
    worst, worst_rel = 0.0, 0.0
    at = (0, 0, 0)
    at_rel = (0, 0, 0)
    for r in range(n):
        for t in range(T):
            for c in range(m):
                v = V[r, t, c]
                if v < v_min[t, c]:
                    v_min[t, c] = v
                if v > v_max[t, c]:
                    v_max[t, c] = v
                b = _beyond(v, hi[t, c], lo[t, c])
                if b > 0:
                    outside_tc[t, c] += 1
                    leaving[r] = True
                    q = b / width[t, c] if width[t, c] != 0 else np.inf
                    if b > worst:
                        worst, at = b, (r, t, c)
                    if q > worst_rel:
                        worst_rel, at_rel = q, (r, t, c)
    return leaving, worst, at, worst_rel, at_rel


@njit(cache=True)
def _scan(V, hi, lo, width):
    """One pass over V for :func:`witnesses`: each row with a value beyond [lo, hi] (the :func:`excess`
    of it, > 0), where its excess over the width is largest (a zero width: infinite; the first such
    point in (t, i) order), that excess and that ratio. A NaN value is never beyond."""
    n, T, m = V.shape
    rows = np.empty(n, dtype=np.int64)
    ts = np.empty(n, dtype=np.int64)
    cs = np.empty(n, dtype=np.int64)
    ex = np.empty(n)
    rel = np.empty(n)
    k = 0
    for r in range(n):
        best, bt, bc, be = -1.0, -1, -1, 0.0
        for t in range(T):
            for c in range(m):
                b = _beyond(V[r, t, c], hi[t, c], lo[t, c])
                if b > 0:
                    q = b / width[t, c] if width[t, c] > 0 else np.inf
                    if q > best:
                        best, bt, bc, be = q, t, c, b
        if bt >= 0:
            rows[k], ts[k], cs[k], ex[k], rel[k] = r, bt, bc, be, best
            k += 1
    return rows[:k], ts[:k], cs[:k], ex[:k], rel[:k]
