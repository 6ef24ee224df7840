"""Counterexample-guided refinement of the sensitivity bounds: the paper's falsification made into a
loop that ends when no known trajectory leaves the over-approximation of Proposition 1.

Proposition 1 holds for a parameter p when the sensitivity bounds hold on the segment from p to the
vertex π̄ⁱ(t) (or π̲ⁱ(t)) used at (t, i): g(p) = Φ_i(t; p) − dⁱ(t)·p is then monotone along it. A
known trajectory Φ(p) outside [r̲, r̄] is therefore a witness that some sensitivity on that segment
lies outside the bounds. Each round

1. checks every known trajectory against the current over-approximation (:func:`sts_core.validation.witnesses`);
2. computes the sensitivity of each new witness, and for a witness that leaves again those at
   ``n_segment`` points of its segment p → π, at the (t, i) where it leaves most, and runs the
   falsification searches (:func:`sts_core.falsification.local_search`) from the worst witnesses;
3. widens the bounds with every sensitivity found (`eq:SamplingApproach` over the union of all
   points), and redoes Proposition 1.

Every point whose sensitivity was computed is a known trajectory from then on. The loop stops when
a check finds no witness after at least one search, or when ``max_rounds`` rounds have widened the
bounds (the budget): then :attr:`Refinement.converged` is False and the witnesses left are kept.

Holdout. The i.i.d. validation set is checked only once the loop has converged on everything else,
so the holdout bound ε = Bin⁻¹(k, M, β) (:func:`holdout_bound`) is a statement about that
over-approximation. If some of its trajectories leave, they feed the loop too, and the final
over-approximation is the hull of that one and the refined one: it contains the one the holdout
set judged, so the probability of leaving the final one is ≤ ε as well.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .bounds import combine_bounds
from .falsification import LocalSearchResult
from .overapprox import Evaluate, OverApproximation, over_approximate
from .validation import Witnesses, witnesses


def holdout_bound(k: int, M: int, beta: float) -> float:
    """ε = Bin⁻¹(k, M, β): with k of M i.i.d. trajectories leaving a set fixed before they were drawn,
    the probability that a new one leaves is ≤ ε with confidence 1 − β (the Clopper–Pearson upper
    limit, the holdout bound of Dietrich, Devonport, Tu and Arcak). k = 0 gives 1 − β^(1/M)."""
    if int(M) != M or M < 1:
        raise ValueError(f"M: need a positive whole number of holdout samples, got {M}")
    if int(k) != k or not 0 <= k <= M:
        raise ValueError(f"k: need a whole number of leaving samples in [0, M = {M}], got {k}")
    if not 0 < beta < 1:
        raise ValueError(f"beta: need a confidence parameter in (0, 1), got {beta}")
    if k == M:
        return 1.0
    from scipy.stats import beta as beta_distribution  # here: scipy.stats costs 0.6 s to import in every worker

    return float(beta_distribution.ppf(1.0 - beta, k + 1, M - k))


@dataclass(frozen=True, eq=False)
class Found:
    """Witnesses found in one set of known trajectories: ``p`` (k, n_p) their parameters; ``counts``
    whatever the caller counts alongside (e.g. samples leaving each of x, y, u, and the set's size)."""

    source: str
    witnesses: Witnesses
    p: np.ndarray
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.witnesses)


CheckKnown = Callable[[np.ndarray, np.ndarray], Sequence[Found]]
SensitivityBoundsFn = Callable[[np.ndarray], tuple[tuple[np.ndarray, np.ndarray], np.ndarray]]
SearchFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Sequence[LocalSearchResult]]


@dataclass(frozen=True, eq=False)
class RefinementRound:
    """One round: what the check found (``found``, against the bounds the round started from), how many
    points it added (on witness segments and by the searches), the bound entries widened (in all and
    per output component, ``widened_per_output``), the distinct vertices of the new Proposition 1
    (``vertices``), J_F(t) of the searches (min over every evaluated p; None without a search) and the
    wall time."""

    index: int
    phase: str
    found: tuple[Found, ...]
    n_segment_points: int
    n_search_points: int
    n_widened: int
    n_vertices: int
    J_F_t: np.ndarray | None
    search_starts: np.ndarray
    time: float
    widened_per_output: np.ndarray | None = None
    vertices: np.ndarray | None = None

    @property
    def n_witnesses(self) -> int:
        return sum(len(f) for f in self.found)


@dataclass(frozen=True, eq=False)
class Refinement:
    """Result of :func:`refine`: widened bounds S_lower/S_upper (T, n_out, n_p), the final
    over-approximation lower/upper (T, n_out) (``oa`` is its Proposition 1; they differ only by the
    hull with the held-out bounds, :attr:`holdout_fed`), the rounds, ``remaining`` (what still leaves the final bounds; empty when
    converged), ``holdout`` (what the holdout check found) with ``holdout_lower/upper``, the bounds it judged,
    the evidence points P_evidence (k, n_p) with the round that added each and their values V_evidence
    (k, T, n_out), NaN rows where the integration failed, and the wall time."""

    S_lower: np.ndarray
    S_upper: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    oa: OverApproximation
    rounds: tuple[RefinementRound, ...]
    converged: bool
    remaining: tuple[Found, ...]
    holdout: Found | None
    holdout_lower: np.ndarray | None
    holdout_upper: np.ndarray | None
    P_evidence: np.ndarray
    evidence_round: np.ndarray
    time: float
    V_evidence: np.ndarray | None = None

    @property
    def holdout_fed(self) -> bool:
        """Holdout trajectories left and fed the loop: the final bounds are then the hull of the
        held-out ones and the refined ones."""
        return any(r.phase == "holdout" for r in self.rounds)


def segment_points(p: np.ndarray, vertex: np.ndarray, n: int) -> np.ndarray:
    """n points p + s(π − p), s = 0, 1/(n−1), …, 1 (p alone for n = 1): (n, n_p)."""
    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    return p[None, :] + s[:, None] * (vertex - p)[None, :]


def _segments(found: Sequence[Found], oa: OverApproximation, n: int, max_points: int, fed: set[bytes]
              ) -> np.ndarray:
    """New evidence from the witnesses, worst first, at most ``max_points`` distinct rows: a witness seen
    for the first time gives its own parameters; one that leaves again gives ``n`` points of its
    segment to the Proposition-1 vertex where it leaves most. ``fed`` (updated) holds the witnesses
    already fed."""
    rows = [(w.excess_relative[k], f.p[k], w.t[k], w.component[k], w.side[k])
            for f in found for w in (f.witnesses,) for k in range(len(w))]
    rows.sort(key=lambda r: -r[0])
    out: list[np.ndarray] = []
    seen: set[bytes] = set()
    for _, p, t, i, side in rows:
        vertex = oa.pi_upper[t, i] if side > 0 else oa.pi_lower[t, i]
        first = p.tobytes() not in fed
        fed.add(p.tobytes())
        for q in (p[None, :] if first else segment_points(p, vertex, n)):
            key = q.tobytes()
            if key not in seen:
                seen.add(key)
                out.append(q)
        if len(out) >= max_points:
            break
    n_p = oa.pi_lower.shape[2]
    return np.array(out[:max_points]).reshape(-1, n_p)


def _worst_starts(found: Sequence[Found], k: int) -> np.ndarray:
    rows = sorted(((f.witnesses.excess_relative[j], f.p[j]) for f in found for j in range(len(f))),
                  key=lambda r: -r[0])
    out: list[np.ndarray] = []
    for _, p in rows:
        if not any(np.array_equal(p, q) for q in out):
            out.append(p)
        if len(out) == k:
            break
    return np.array(out)


def refine(S_lower: np.ndarray, S_upper: np.ndarray, box_lower: np.ndarray, box_upper: np.ndarray, *,
           evaluate: Evaluate, check_known: CheckKnown, sensitivity_bounds: SensitivityBoundsFn,
           search: SearchFn | None = None, fallback_starts: Callable[[int, int], np.ndarray] | None = None,
           check_holdout: Callable[[np.ndarray, np.ndarray], Found] | None = None, max_rounds: int = 8,
           starts: int = 4, n_segment: int = 4, max_points: int = 2048, rtol: float = 0.0, atol: float = 0.0,
           log: Callable[[str], None] | None = None,
           together: Callable[[Sequence[Callable[[], object]]], list] | None = None,
           oa: OverApproximation | None = None) -> Refinement:
    """The loop of the module docstring, from sampled bounds S_lower/S_upper (T, n_out, n_p).

    ``evaluate(vertices)`` → values (m, T, n_out) (Proposition 1's vertex simulations);
    ``check_known(lower, upper)`` → the witnesses among the stored known trajectories;
    ``sensitivity_bounds(P)`` → ((S̲, S̄) (T, n_out, n_p): the NaN-aware elementwise min and max of the
    points' sensitivities, all the widening needs of them; values (k, T, n_out), NaN rows where the
    integration failed), so that k full sensitivities need not travel; ``search(starts, S_lower, S_upper)`` → one local search per start (with
    P_evaluated/V_evaluated), starting from the worst witnesses, topped up by
    ``fallback_starts(round, k)``; ``check_holdout(lower, upper)`` → the holdout set's witnesses.
    ``rtol``/``atol``: the containment tolerance of :func:`sts_core.validation.tolerance`.
    ``together(thunks)`` → their results in order: runs a round's searches and segment sensitivities,
    which are independent, at once (e.g. on one cluster); by default one after the other. ``oa``:
    Proposition 1 of S_lower/S_upper when the caller has it already.
    """
    t_start = time.perf_counter()
    say = log or (lambda _m: None)
    together = together or (lambda thunks: [thunk() for thunk in thunks])
    lo, up = np.asarray(box_lower, dtype=float), np.asarray(box_upper, dtype=float)
    L, U = np.array(S_lower, dtype=float), np.array(S_upper, dtype=float)
    n_p = L.shape[2]
    oa = oa if oa is not None else over_approximate(L, U, lo, up, evaluate)
    hull: tuple[np.ndarray, np.ndarray] | None = None
    ev_P: list[np.ndarray] = []
    ev_V: list[np.ndarray] = []
    ev_round: list[np.ndarray] = []
    rounds: list[RefinementRound] = []
    fed: set[bytes] = set()
    holdout = holdout_lower = holdout_upper = None
    searched = search is None
    converged = False
    phase = "refine"

    def final_bounds(oa_: OverApproximation) -> tuple[np.ndarray, np.ndarray]:
        if hull is None:
            return oa_.lower, oa_.upper
        return np.minimum(hull[0], oa_.lower), np.maximum(hull[1], oa_.upper)

    def check(lower, upper) -> list[Found]:
        found = [f for f in check_known(lower, upper)]
        if ev_V:
            P_all, V_all = np.concatenate(ev_P), np.concatenate(ev_V)
            w = witnesses(V_all, lower, upper, rtol=rtol, atol=atol)
            found.append(Found("evidence", w, P_all[w.index], {"n": len(P_all)}))
        if hull is not None:
            found.append(check_holdout(lower, upper))
        return [f for f in found if len(f) or f.source == "holdout"]

    while True:
        t_round = time.perf_counter()
        lower, upper = final_bounds(oa)
        found = check(lower, upper)
        n_found = sum(len(f) for f in found)
        if n_found == 0 and searched:
            if check_holdout is None or holdout is not None:
                converged = True
                break
            holdout = check_holdout(lower, upper)
            holdout_lower, holdout_upper = lower, upper
            say(f"holdout: {len(holdout)} of {holdout.counts.get('n', '?')} trajectories leave")
            if not len(holdout):
                converged = True
                break
            hull, phase, found = (lower, upper), "holdout", [holdout]
        if len(rounds) >= max_rounds:
            break
        # new evidence: the witnesses' segments, and searches from the worst witnesses
        P_seg = _segments(found, oa, n_segment, max_points, fed) if found else np.empty((0, n_p))
        st = np.empty((0, n_p))
        if search is not None:
            st = _worst_starts(found, starts) if found else np.empty((0, n_p))
            if len(st) < starts and fallback_starts is not None:
                st = np.concatenate([st.reshape(-1, n_p), fallback_starts(len(rounds), starts - len(st))])
        # the searches (the longer tasks, first) and the segments' sensitivities are independent
        results, segment = together([
            (lambda: list(search(st, L, U))) if search is not None and len(st) else list,
            (lambda: sensitivity_bounds(P_seg)) if len(P_seg) else tuple])
        L_new, U_new = L, U
        new_P, new_V = [], []
        if len(P_seg):
            S_seen, V = segment
            L_new, U_new = combine_bounds([(L_new, U_new), S_seen], check=False)
            new_P.append(P_seg)
            new_V.append(np.asarray(V, dtype=float))
        J_F_t, n_search = None, 0
        if search is not None:
            for res in results:
                if np.isfinite(res.J_best):
                    L_new, U_new = combine_bounds([(L_new, U_new), (res.S_seen_lower, res.S_seen_upper)], check=False)
                if res.P_evaluated is not None:
                    new_P.append(res.P_evaluated)
                    new_V.append(res.V_evaluated)
                    n_search += len(res.P_evaluated)
            if results:
                J_F_t = np.fmin.reduce([res.J_F_t_min for res in results])
            searched = True
        widened = (L_new < L) | (U_new > U)
        n_widened = int(np.sum(widened))
        for P, V in zip(new_P, new_V):
            ev_P.append(P)
            ev_V.append(V)
            ev_round.append(np.full(len(P), len(rounds)))
        L, U = L_new, U_new
        oa = over_approximate(L, U, lo, up, evaluate)
        rounds.append(RefinementRound(len(rounds), phase, tuple(found), len(P_seg), n_search, n_widened,
                                      oa.n_vertices, J_F_t, st, time.perf_counter() - t_round,
                                      widened.sum(axis=(0, 2)), oa.vertices))
        say(f"refinement round {len(rounds)}: {n_found} witness(es) "
            f"({', '.join(f'{f.source} {len(f)}' for f in found) or 'none'}), {len(P_seg)} segment and {n_search} "
            f"search points, {n_widened} bound entries widened, {oa.n_vertices} vertices")
    lower, upper = final_bounds(oa)
    remaining = tuple(found) if not converged else ()
    if check_holdout is not None and holdout is None:  # budget spent before the holdout check
        holdout = check_holdout(lower, upper)
        holdout_lower, holdout_upper = lower, upper
        if len(holdout):
            remaining = remaining + (holdout,)
    P_evidence = np.concatenate(ev_P) if ev_P else np.empty((0, n_p))
    V_evidence = np.concatenate(ev_V) if ev_V else np.empty((0, *L.shape[:2]))
    return Refinement(L, U, lower, upper, oa, tuple(rounds), converged, remaining, holdout, holdout_lower,
                      holdout_upper, P_evidence, np.concatenate(ev_round) if ev_round else np.empty(0, dtype=int),
                      time.perf_counter() - t_start, V_evidence)
