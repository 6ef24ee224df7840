"""Interval over-approximation of reachable sets from sensitivity bounds (Proposition 1).

For a trajectory function Φ (a state Φ^x, or a static system Ψ^y = ζ(Φ^x, p), Ψ^u = K(t, Φ^x, p):
`eq:static system y`, `eq:static system u`) with sensitivity bounds S̲(t) ≤ ∂Φ/∂p ≤ S̄(t) over the
box [p̲, p̄] (Assumption 1), `eq:param bounds for OA` picks, per time t, output i and parameter j
(S*_ij = (S̲_ij + S̄_ij)/2 the centre of the bound interval):

    S*_ij ≥ 0:  π̲ⁱ_j = p̲_j,  π̄ⁱ_j = p̄_j,  dⁱ_j = min(0, S̲_ij)
    S*_ij < 0:  π̲ⁱ_j = p̄_j,  π̄ⁱ_j = p̲_j,  dⁱ_j = max(0, S̄_ij)

and Proposition 1 gives  r̲_i = Φ_i(π̲ⁱ) − dⁱ·(π̲ⁱ − π̄ⁱ),  r̄_i = Φ_i(π̄ⁱ) + dⁱ·(π̲ⁱ − π̄ⁱ),  tight where
every dⁱ_j = 0. Why it holds: g(p) = Φ_i(p) − dⁱ·p is monotone in each p_j (increasing when S*_ij ≥ 0,
decreasing otherwise) because ∂g/∂p_j = S_ij − dⁱ_j has a fixed sign, so g is extremal at π̲ⁱ, π̄ⁱ, and
dⁱ·p is extremal at π̄ⁱ (min) and π̲ⁱ (max). A corollary used as a diagnostic: if r̲_i(t) > r̄_i(t),
the sensitivity bounds cannot satisfy Assumption 1 (`OverApproximation.inverted`).

Every π is a vertex of the box, and the same vertex recurs over many (t, i): the vertices are
deduplicated (:func:`distinct_vertices`) so that each is simulated once, by a user callable
``evaluate(vertices (m, n_p)) -> values (m, T, n_out)`` (for the STS closed loop: one batched
simulation of all vertices, then ζ for y or the feedback law for u). Several outputs can share one
call: stack their sensitivity bounds along the output axis and let ``evaluate`` return the stacked
values (e.g. [x, ζ(x,p), K(t,x,p)], 14 outputs), so the union of their vertices is simulated once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

Evaluate = Callable[[np.ndarray], np.ndarray]


def _bounds_arrays(S_lower, S_upper, p_lower, p_upper):
    S_lower, S_upper = np.asarray(S_lower, dtype=float), np.asarray(S_upper, dtype=float)
    p_lower, p_upper = np.asarray(p_lower, dtype=float), np.asarray(p_upper, dtype=float)
    if S_lower.ndim != 3 or S_lower.shape != S_upper.shape:
        raise ValueError(f"S_lower/S_upper: expected two arrays of one shape (T, n_out, n_p), got "
                         f"{S_lower.shape} and {S_upper.shape}")
    n_p = S_lower.shape[2]
    if p_lower.shape != (n_p,) or p_upper.shape != (n_p,):
        raise ValueError(f"p_lower/p_upper: expected vectors of length n_p = {n_p}, got {p_lower.shape} and {p_upper.shape}")
    if not (np.all(np.isfinite(S_lower)) and np.all(np.isfinite(S_upper))):
        raise ValueError("S_lower/S_upper: sensitivity bounds must be finite")
    if np.any(S_lower > S_upper):
        t, i, j = np.argwhere(S_lower > S_upper)[0]
        raise ValueError(f"S_lower > S_upper at (t={t}, i={i}, j={j}): {S_lower[t, i, j]} > {S_upper[t, i, j]}")
    if not (np.all(np.isfinite(p_lower)) and np.all(np.isfinite(p_upper))) or np.any(p_lower > p_upper):
        j = int(np.argmax(~(p_lower <= p_upper)))
        raise ValueError(f"p_lower/p_upper: need finite p_lower <= p_upper, parameter {j}: [{p_lower[j]}, {p_upper[j]}]")
    return S_lower, S_upper, p_lower, p_upper


def vertex_parameters(S_lower: np.ndarray, S_upper: np.ndarray, p_lower: np.ndarray, p_upper: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """π̲ⁱ(t), π̄ⁱ(t) and dⁱ(t) of `eq:param bounds for OA`, each (T, n_out, n_p), from S bounds (T, n_out, n_p)."""
    S_lower, S_upper, p_lower, p_upper = _bounds_arrays(S_lower, S_upper, p_lower, p_upper)
    nonneg = 0.5 * (S_lower + S_upper) >= 0.0
    pi_lower = np.where(nonneg, p_lower, p_upper)
    pi_upper = np.where(nonneg, p_upper, p_lower)
    d = np.where(nonneg, np.minimum(0.0, S_lower), np.maximum(0.0, S_upper))
    return pi_lower, pi_upper, d


def distinct_vertices(pi_lower: np.ndarray, pi_upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct rows among all π̲ⁱ(t), π̄ⁱ(t): ``vertices`` (m, n_p) (sorted, np.unique) and
    ``index_lower``, ``index_upper`` (T, n_out) with vertices[index_lower[t, i]] == pi_lower[t, i].

    The naive count (one simulation per (t, i, lower/upper)) is 2·T·n_out = ``2 * index_lower.size``.
    """
    pi_lower, pi_upper = np.asarray(pi_lower, dtype=float), np.asarray(pi_upper, dtype=float)
    if pi_lower.ndim != 3 or pi_lower.shape != pi_upper.shape:
        raise ValueError(f"pi_lower/pi_upper: expected two arrays of one shape (T, n_out, n_p), got "
                         f"{pi_lower.shape} and {pi_upper.shape}")
    T, n_out, n_p = pi_lower.shape
    rows = np.concatenate([pi_lower.reshape(-1, n_p), pi_upper.reshape(-1, n_p)])
    vertices, inverse = np.unique(rows, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return vertices, inverse[: T * n_out].reshape(T, n_out), inverse[T * n_out:].reshape(T, n_out)


def proposition1(values_at_lower: np.ndarray, values_at_upper: np.ndarray, pi_lower: np.ndarray,
                 pi_upper: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Proposition 1: r̲, r̄ (T, n_out) and ``tight`` (T,) (all dⁱ_j(t) = 0).

    values_at_lower[t, i] = Φ_i(t; π̲ⁱ(t)), values_at_upper[t, i] = Φ_i(t; π̄ⁱ(t)).
    """
    vl, vu = np.asarray(values_at_lower, dtype=float), np.asarray(values_at_upper, dtype=float)
    pi_lower, pi_upper, d = (np.asarray(a, dtype=float) for a in (pi_lower, pi_upper, d))
    if vl.shape != vu.shape or vl.shape != d.shape[:2] or pi_lower.shape != d.shape or pi_upper.shape != d.shape:
        raise ValueError(f"proposition1: shapes disagree: values {vl.shape}/{vu.shape} (T, n_out), "
                         f"pi/d {pi_lower.shape}/{pi_upper.shape}/{d.shape} (T, n_out, n_p)")
    correction = np.einsum("tij,tij->ti", d, pi_lower - pi_upper)  # dⁱ(t)·(π̲ⁱ − π̄ⁱ) ≥ 0
    return vl - correction, vu + correction, np.all(d == 0.0, axis=(1, 2))


@dataclass(frozen=True, eq=False)
class OverApproximation:
    """[r̲(t), r̄(t)] of Proposition 1 with what produced it.

    lower, upper (T, n_out); tight (T,): Proposition 1's tightness condition (all d = 0) at t;
    inverted (T, n_out): r̲ > r̄, proof that the sensitivity bounds violate Assumption 1 there;
    vertices (m, n_p) simulated, n_vertices = m, n_naive = 2·T·n_out; index_lower/index_upper (T, n_out)
    into vertices; pi_lower, pi_upper, d (T, n_out, n_p) of `eq:param bounds for OA`.
    """

    lower: np.ndarray
    upper: np.ndarray
    tight: np.ndarray
    inverted: np.ndarray
    n_vertices: int
    n_naive: int
    vertices: np.ndarray
    index_lower: np.ndarray
    index_upper: np.ndarray
    pi_lower: np.ndarray
    pi_upper: np.ndarray
    d: np.ndarray


def _evaluated(evaluate: Evaluate, vertices: np.ndarray, T: int, n_out: int) -> np.ndarray:
    values = np.asarray(evaluate(vertices), dtype=float)
    if values.shape != (len(vertices), T, n_out):
        raise ValueError(f"evaluate: expected values of shape (m, T, n_out) = {(len(vertices), T, n_out)}, got {values.shape}")
    return values


def _gather(values: np.ndarray, index: np.ndarray, vertices: np.ndarray, side: str) -> np.ndarray:
    T, n_out = index.shape
    out = values[index, np.arange(T)[:, None], np.arange(n_out)[None, :]]
    bad = ~np.isfinite(out)
    if bad.any():
        t, i = np.argwhere(bad)[0]
        k = int(index[t, i])
        raise ValueError(f"evaluate: non-finite value at the {side} vertex of output {i} at time index {t} "
                         f"(vertex {k}: {vertices[k].tolist()}); {int(bad.sum())} (t, i) affected. A failed "
                         f"vertex simulation leaves the over-approximation undefined there.")
    return out


def _result(vl, vu, pi_lower, pi_upper, d, vertices, il, iu) -> OverApproximation:
    lower, upper, tight = proposition1(vl, vu, pi_lower, pi_upper, d)
    return OverApproximation(lower, upper, tight, lower > upper, len(vertices), 2 * il.size, vertices, il, iu,
                             pi_lower, pi_upper, d)


def over_approximate(S_lower: np.ndarray, S_upper: np.ndarray, box_lower: np.ndarray, box_upper: np.ndarray,
                     evaluate: Evaluate) -> OverApproximation:
    """Proposition 1 with each distinct vertex evaluated once (one call ``evaluate(vertices)``).

    S_lower, S_upper (T, n_out, n_p) sensitivity bounds; box_lower, box_upper (n_p,);
    ``evaluate(vertices (m, n_p)) -> (m, T, n_out)`` values of Φ along the whole time grid.
    """
    pi_lower, pi_upper, d = vertex_parameters(S_lower, S_upper, box_lower, box_upper)
    vertices, il, iu = distinct_vertices(pi_lower, pi_upper)
    T, n_out = il.shape
    values = _evaluated(evaluate, vertices, T, n_out)
    vl, vu = _gather(values, il, vertices, "lower"), _gather(values, iu, vertices, "upper")
    return _result(vl, vu, pi_lower, pi_upper, d, vertices, il, iu)


def over_approximate_naive(S_lower: np.ndarray, S_upper: np.ndarray, box_lower: np.ndarray,
                           box_upper: np.ndarray, evaluate: Evaluate, batch_size: int | None = None
                           ) -> OverApproximation:
    """Proposition 1 as written, one evaluation per (t, i, lower/upper): 2·T·n_out rows, no reuse.

    The reference for :func:`over_approximate` (same result when ``evaluate`` is a deterministic function
    of each row). ``batch_size`` rows per ``evaluate`` call (default: all at once; 1: truly one at a time).
    """
    pi_lower, pi_upper, d = vertex_parameters(S_lower, S_upper, box_lower, box_upper)
    T, n_out, n_p = d.shape
    rows = np.concatenate([pi_lower.reshape(-1, n_p), pi_upper.reshape(-1, n_p)])
    step = len(rows) if batch_size is None else int(batch_size)
    values = np.concatenate([_evaluated(evaluate, rows[k:k + step], T, n_out) for k in range(0, len(rows), step)])
    index = np.arange(len(rows))
    il, iu = index[: T * n_out].reshape(T, n_out), index[T * n_out:].reshape(T, n_out)
    vl, vu = _gather(values, il, rows, "lower"), _gather(values, iu, rows, "upper")
    return _result(vl, vu, pi_lower, pi_upper, d, rows, il, iu)
