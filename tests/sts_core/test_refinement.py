"""The counterexample-guided refinement loop, the witnesses it feeds on, and the holdout bound.

Toy systems in closed form (no integration): x(t; p) = t·h(p), so S(t; p) = t·∇h(p), with a narrow
Gaussian feature in h that sampling misses.
"""

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import binom, qmc

from sts_core.bounds import sampled_bounds
from sts_core.falsification import local_search
from sts_core.overapprox import over_approximate
from sts_core.refinement import Found, holdout_bound, refine, segment_points
from sts_core.validation import witnesses

T = np.linspace(0.0, 1.0, 11)
LO, UP = np.zeros(2), np.ones(2)


class Feature:
    """h(p) = p1 + p2 + a·exp(−|p − c|²/(2σ²)): a bump (a > 0) or a dip (a < 0) of width σ at c."""

    def __init__(self, a: float, c, sigma: float):
        self.a, self.c, self.sigma = a, np.asarray(c, dtype=float), sigma

    def h(self, P):
        return P[:, 0] + P[:, 1] + self.a * np.exp(-((P - self.c) ** 2).sum(1) / (2 * self.sigma**2))

    def values(self, P):
        return T[None, :, None] * self.h(P)[:, None, None]

    def sensitivities(self, P):
        e = np.exp(-((P - self.c) ** 2).sum(1) / (2 * self.sigma**2))
        grad = 1.0 - self.a * e[:, None] * (P - self.c) / self.sigma**2
        return T[None, :, None, None] * grad[:, None, None, :], self.values(P)


def _lhs(n, seed):
    return qmc.scale(qmc.LatinHypercube(d=2, rng=np.random.default_rng(seed)).random(n), LO, UP)


def _grid(n=201):
    g = np.linspace(0.0, 1.0, n)
    return np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)


def _known(system, P, name="P_b"):
    def check(lower, upper):
        w = witnesses(system.values(P), lower, upper)
        return [Found(name, w, P[w.index], {"n": len(P)})]
    return check


def test_holdout_bound_against_hand_computed_values():
    assert holdout_bound(0, 500, 1e-3) == pytest.approx(0.0137, abs=5e-5)
    assert holdout_bound(0, 500, 1e-6) == pytest.approx(0.0273, abs=5e-5)
    assert holdout_bound(0, 500, 1e-6) == pytest.approx(1 - 1e-6 ** (1 / 500), rel=1e-12)
    # k > 0: ε solves P[Bin(M, ε) ≤ k] = β, found here by root finding on the binomial CDF
    for k, M, beta in ((3, 500, 1e-6), (1, 10, 0.05), (40, 1000, 1e-3)):
        eps = brentq(lambda e: binom.cdf(k, M, e) - beta, 1e-12, 1 - 1e-12, xtol=1e-14)
        assert holdout_bound(k, M, beta) == pytest.approx(eps, rel=1e-9)
    # M = 10, k = 1, β = 0.05: (1 − ε)^10 + 10 ε (1 − ε)^9 = 0.05 at ε = 0.3942 (by hand, Newton's method)
    assert holdout_bound(1, 10, 0.05) == pytest.approx(0.3942, abs=1e-4)
    assert holdout_bound(10, 10, 0.05) == 1.0


@pytest.mark.parametrize("args, field", [((0, 0, 0.1), "M"), ((5, 4, 0.1), "k"), ((0, 10, 1.0), "beta"),
                                         ((0, 10, 0.0), "beta"), ((1.5, 10, 0.1), "k")])
def test_holdout_bound_refuses_bad_input(args, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        holdout_bound(*args)


def test_witnesses_locate_the_worst_relative_excess():
    lower = np.zeros((3, 2))
    upper = np.array([[1.0, 10.0], [1.0, 10.0], [1.0, 10.0]])
    V = np.full((4, 3, 2), 0.5)
    V[1, 2, 1] = 11.0      # 1.0 above a width of 10 (0.1)
    V[1, 0, 0] = -0.2      # 0.2 below a width of 1 (0.2): the worst relative excess of sample 1
    V[2, 1, 1] = 10.0 + 1e-7  # within rtol 1e-6 of 10: inside
    V[3, 0, 0] = np.nan    # failed: not a witness
    w = witnesses(V, lower, upper, rtol=1e-6)
    assert w.index.tolist() == [1]
    assert (w.t[0], w.component[0], w.side[0]) == (0, 0, -1)
    # beyond the tolerance 1e-6·max(|0|, |1|)
    assert w.excess[0] == pytest.approx(0.2 - 1e-6, rel=1e-12) and w.excess_relative[0] == pytest.approx(0.2 - 1e-6)
    assert witnesses(V, lower, upper).index.tolist() == [1, 2]  # exact comparison: sample 2 leaves by 1e-7


def _numpy_witnesses(V, lower, upper, rtol, atol):
    """Where each leaving row leaves most, in array operations (the compiled scan's independent path)."""
    tol = atol + rtol * np.maximum(np.abs(lower), np.abs(upper))
    with np.errstate(invalid="ignore"):
        beyond = np.fmax(V - (upper + tol), (lower - tol) - V)
        outside = beyond > 0
    rows = np.flatnonzero(outside.any(axis=(1, 2)))
    width = upper - lower
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(outside[rows], np.where(width > 0, beyond[rows] / width, np.inf), -1.0)
    k = np.argmax(rel.reshape(len(rows), -1), axis=1)
    t, i = np.unravel_index(k, lower.shape)
    return rows, t, i, beyond[rows, t, i], rel.reshape(len(rows), -1)[np.arange(len(rows)), k]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_witnesses_equal_array_operations_on_random_values(seed):
    """Random values around random bounds, with zero widths, NaN rows and ties of the largest ratio
    (the first in (t, i) order wins, as np.argmax): the same rows, points, excesses and ratios, bit for bit."""
    rng = np.random.default_rng(seed)
    lower = rng.normal(size=(40, 7))
    upper = lower + rng.uniform(0, 2, size=lower.shape)
    zero = rng.uniform(size=lower.shape) < 0.1
    upper[zero] = lower[zero]  # zero widths
    V = lower + rng.uniform(size=(300, 40, 7)) * (upper - lower)
    push = rng.uniform(size=V.shape) < 0.003  # a few points outside, by up to 0.3, either side
    V[push] = np.where(rng.uniform(size=push.sum()) < 0.5, np.broadcast_to(lower, V.shape)[push] - rng.uniform(0, 0.3, push.sum()),
                       np.broadcast_to(upper, V.shape)[push] + rng.uniform(0, 0.3, push.sum()))
    V[rng.uniform(size=300) < 0.05, 5:] = np.nan
    V[7] = upper + 0.5 * (upper - lower)  # every point of row 7 at the same ratio 0.5 (zero widths: inf)
    w = witnesses(V, lower, upper, rtol=1e-3, atol=1e-4)
    rows, t, i, e, rel = _numpy_witnesses(V, lower, upper, 1e-3, 1e-4)
    assert 50 < len(rows) < 300 and 7 in rows.tolist()
    for got, want in ((w.index, rows), (w.t, t), (w.component, i), (w.excess, e), (w.excess_relative, rel)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(w.side, np.where(V[rows, t, i] > upper[t, i], 1, -1))


def _bounds_of(system):
    """What the refinement asks of a batch of points: the min and max of their sensitivities, and their values."""
    def fn(P):
        S, V = system.sensitivities(P)
        return sampled_bounds(S, check=False), V
    return fn


def test_segment_points_run_from_the_witness_to_the_vertex():
    p, v = np.array([0.2, 0.4]), np.array([1.0, 0.0])
    np.testing.assert_allclose(segment_points(p, v, 3), [[0.2, 0.4], [0.6, 0.2], [1.0, 0.0]])
    np.testing.assert_array_equal(segment_points(p, v, 1), [p])


def test_the_loop_finds_a_dip_that_sampling_misses():
    """A narrow dip (σ = 0.05) that none of 12 samples comes near: the sampled over-approximation misses
    it; the searches find sensitivities there, the bounds widen, and nothing known leaves in the end."""
    dip = Feature(-3.0, (0.6, 0.3), 0.05)
    P_b = _lhs(12, 0)
    assert np.sqrt(((P_b - dip.c) ** 2).sum(1)).min() > 3 * dip.sigma
    L, U = sampled_bounds(dip.sensitivities(P_b)[0])
    sampled = over_approximate(L, U, LO, UP, dip.values)
    assert len(witnesses(dip.values(dip.c[None]), sampled.lower, sampled.upper)) == 1  # the dip leaves

    def search(starts, L_, U_):
        return [local_search(dip.sensitivities, s, L_, U_, LO, UP, max_calls=8, maxiter=6) for s in starts]

    res = refine(L, U, LO, UP, evaluate=dip.values, check_known=_known(dip, P_b), sensitivity_bounds=_bounds_of(dip),
                 search=search, fallback_starts=lambda r, k: _lhs(k, 10 + r), max_rounds=8, starts=4)
    assert res.converged and res.remaining == ()
    assert res.rounds[0].n_widened > 0 and res.rounds[0].n_search_points > 0
    assert np.min(res.S_lower) < np.min(L) - 1.0  # widened by more than the sampled range
    known = np.concatenate([P_b, res.P_evidence])
    assert len(witnesses(dip.values(known), res.lower, res.upper)) == 0
    assert len(res.evidence_round) == len(res.P_evidence)
    # here the widened bounds cover the dip itself, and the whole box on a fine grid
    assert len(witnesses(dip.values(_grid()), res.lower, res.upper)) == 0


def test_a_witness_that_leaves_again_feeds_its_segment():
    """A known point at the top of a bump whose own sensitivity lies inside the bounds (the bump's
    gradient vanishes there): round 1 feeds that point and changes nothing; round 2 feeds its segment
    to the vertex, whose sensitivities on the bump's flank widen the bounds (no search at all)."""
    bump = Feature(1.0, (0.85, 0.5), 0.08)
    P_b = _lhs(12, 8)
    assert np.sqrt(((P_b - bump.c) ** 2).sum(1)).min() > 2.5 * bump.sigma
    L, U = sampled_bounds(bump.sensitivities(P_b)[0])
    top = bump.c[None]
    known = _known(bump, np.concatenate([P_b, top]))
    res = refine(L, U, LO, UP, evaluate=bump.values, check_known=known, sensitivity_bounds=_bounds_of(bump),
                 search=None, max_rounds=8, n_segment=4)
    first, second = res.rounds[0], res.rounds[1]
    assert first.n_witnesses == 1 and first.found[0].witnesses.index.tolist() == [len(P_b)]
    assert first.n_segment_points == 1 and first.n_widened == 0
    # the top leaves again, as a member of P_b and as the evidence point round 1 added: one segment
    assert [f.source for f in second.found] == ["P_b", "evidence"] and second.n_witnesses == 2
    assert second.n_segment_points == 4 and second.n_widened > 0
    assert res.converged
    assert len(witnesses(bump.values(np.concatenate([P_b, top, res.P_evidence])), res.lower, res.upper)) == 0


def test_budget_exhausted_is_reported_with_what_still_leaves():
    bump = Feature(1.0, (0.85, 0.5), 0.08)
    P_b = _lhs(12, 8)
    L, U = sampled_bounds(bump.sensitivities(P_b)[0])
    known = _known(bump, np.concatenate([P_b, bump.c[None]]))
    res = refine(L, U, LO, UP, evaluate=bump.values, check_known=known, sensitivity_bounds=_bounds_of(bump),
                 search=None, max_rounds=1)
    assert not res.converged and len(res.rounds) == 1
    assert [f.source for f in res.remaining] == ["P_b", "evidence"]
    assert [len(f) for f in res.remaining] == [1, 1]
    assert len(witnesses(bump.values(bump.c[None]), res.lower, res.upper)) == 1  # it does still leave


def test_holdout_witnesses_feed_the_loop_and_the_hull_keeps_the_held_out_bounds():
    """P_b misses a dip; no search. The loop converges on P_b at once, the holdout set then finds the dip
    (k > 0 for the bounds it was held out from), feeds it, and the final bounds contain both the
    held-out bounds and every trajectory known by then."""
    dip = Feature(-3.0, (0.6, 0.3), 0.08)
    P_b, P_s = _lhs(12, 0), np.random.default_rng(5).uniform(LO, UP, (200, 2))
    L, U = sampled_bounds(dip.sensitivities(P_b)[0])

    def holdout(lower, upper):
        w = witnesses(dip.values(P_s), lower, upper)
        return Found("holdout", w, P_s[w.index], {"n": len(P_s), "any": len(w)})

    res = refine(L, U, LO, UP, evaluate=dip.values, check_known=_known(dip, P_b), sensitivity_bounds=_bounds_of(dip),
                 check_holdout=holdout, max_rounds=8)
    assert len(res.holdout) > 0 and res.rounds[0].phase == "holdout"
    assert res.holdout_fed and res.converged
    assert np.all(res.lower <= res.holdout_lower) and np.all(res.upper >= res.holdout_upper)
    everything = np.concatenate([P_b, P_s, res.P_evidence])
    assert len(witnesses(dip.values(everything), res.lower, res.upper)) == 0
    eps = holdout_bound(len(res.holdout), len(P_s), 1e-6)
    assert 0 < eps < 1
