"""Validation of over-approximations against Monte Carlo trajectories (the paper's P_s check).

Given values V (n, T, n_out) of Φ (or Ψ^y, Ψ^u) for a second set of parameters and bounds
[r̲(t), r̄(t)] (T, n_out): the fraction of (sample, time, component) points inside, the worst violation,
and how conservative the bounds are (width of [r̲, r̄] over the width of the Monte Carlo hull).
A sample with any NaN (a failed integration) is excluded and counted, never silently dropped.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np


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
            "rtol": self.rtol,
        }


def containment(V: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, rtol: float = 0.0,
                names: Sequence[str] | None = None) -> Containment:
    """Check Monte Carlo values V (n, T, n_out) against bounds lower/upper (T, n_out).

    A point counts as inside when r̲ − tol ≤ v ≤ r̄ + tol with tol = rtol·max(|r̲|, |r̄|) (default 0:
    exact comparison). Samples with any non-finite value are failed: excluded and counted.
    """
    V = np.asarray(V, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if V.ndim != 3 or lower.shape != V.shape[1:] or upper.shape != V.shape[1:]:
        raise ValueError(f"containment: expected V (n, T, n_out) and bounds (T, n_out), got {V.shape}, "
                         f"{lower.shape}, {upper.shape}")
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("containment: bounds must be finite")
    if not (rtol >= 0 and np.isfinite(rtol)):
        raise ValueError(f"rtol: must be a finite non-negative number, got {rtol}")
    if names is not None and len(names) != V.shape[2]:
        raise ValueError(f"names: expected {V.shape[2]} component names, got {len(names)}")
    n, T, n_out = V.shape
    failed = ~np.all(np.isfinite(V), axis=(1, 2))
    idx = np.flatnonzero(~failed)
    Vv = V[idx]
    tol = rtol * np.maximum(np.abs(lower), np.abs(upper))
    excess = np.maximum(lower - tol - Vv, Vv - upper - tol)  # > 0 outside
    outside = excess > 0
    k = len(idx)
    width = upper - lower
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(outside, excess / width, 0.0)
    rel = np.where(outside & (width == 0), np.inf, rel)

    def where_max(a):
        if not outside.any():
            return 0.0, None
        s, t, i = np.unravel_index(int(np.argmax(a)), a.shape)
        return float(a[s, t, i]), (int(idx[s]), int(t), int(i))

    worst, worst_at = where_max(np.where(outside, excess, 0.0))
    worst_rel, worst_rel_at = where_max(rel)

    if k:
        hull = Vv.max(axis=0) - Vv.min(axis=0)  # (T, n_out)
    else:
        hull = np.zeros((T, n_out))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(hull > 0, width / hull, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # components with no positive hull width: NaN
        ratio_median, ratio_max = np.nanmedian(ratio, axis=0), np.nanmax(ratio, axis=0)

    nan = float("nan")
    return Containment(
        n_samples=n, n_failed=int(failed.sum()), failed_samples=np.flatnonzero(failed),
        n_points=k * T * n_out, n_outside=int(outside.sum()),
        fraction_inside=float(1.0 - outside.mean()) if k else nan,
        fraction_inside_per_component=1.0 - outside.mean(axis=(0, 1)) if k else np.full(n_out, nan),
        fraction_inside_per_time=1.0 - outside.mean(axis=(0, 2)) if k else np.full(T, nan),
        trajectories_inside=float(1.0 - outside.any(axis=(1, 2)).mean()) if k else nan,
        worst_excess=worst, worst_excess_index=worst_at,
        worst_excess_relative=worst_rel, worst_excess_relative_index=worst_rel_at,
        width_ratio_median=ratio_median, width_ratio_max=ratio_max, rtol=float(rtol),
        names=tuple(names) if names is not None else None,
    )
