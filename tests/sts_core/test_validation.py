"""Containment of Monte Carlo trajectories in over-approximations (the paper's P_s validation)."""

import json

import numpy as np
import pytest

from sts_core.validation import containment


@pytest.fixture
def case():
    T, n_out = 5, 2
    t = np.arange(T, dtype=float)
    lower = np.stack([-1.0 - t, -2.0 * np.ones(T)], axis=1)
    upper = np.stack([1.0 + t, 2.0 * np.ones(T)], axis=1)
    lower[0], upper[0] = 0.0, 0.0  # a zero-width bound at t = 0 (single initial state)
    V = np.zeros((6, T, n_out))
    V[:, 1:, 0] = np.linspace(-0.5, 0.5, 6)[:, None] * (1 + t[1:])  # hull width (1 + t) for component 0
    V[:, 1:, 1] = np.linspace(-1.0, 1.0, 6)[:, None]                # hull width 2 for component 1
    return V, lower, upper


def test_all_inside_and_width_ratios(case):
    V, lower, upper = case
    c = containment(V, lower, upper, names=("a", "b"))
    assert c.all_inside and c.fraction_inside == 1.0 and c.trajectories_inside == 1.0
    assert c.n_points == 6 * 5 * 2 and c.n_failed == 0 and c.worst_excess == 0.0 and c.worst_excess_index is None
    # bounds of width 2(1 + t) and 4 against hulls of width (1 + t) and 2: ratio 2, t = 0 ignored
    np.testing.assert_allclose(c.width_ratio_median, [2.0, 2.0])
    np.testing.assert_allclose(c.width_ratio_max, [2.0, 2.0])
    d = json.loads(json.dumps(c.to_dict()))
    assert d["fraction_inside_per_component"] == {"a": 1.0, "b": 1.0}


def test_violation_is_located_and_failed_rows_counted(case):
    V, lower, upper = case
    V = V.copy()
    V[4, 3, 1] = 2.3         # 0.3 above a bound of width 4
    V[2, 1, 0] = -2.1        # 0.1 below a bound of width 4 (t = 1)
    V[5, 2, 0] = np.nan      # a failed sample: excluded, counted
    c = containment(V, lower, upper)
    assert c.n_samples == 6 and c.n_failed == 1 and c.failed_samples.tolist() == [5]
    assert c.n_points == 5 * 5 * 2 and c.n_outside == 2
    assert c.fraction_inside == pytest.approx(1 - 2 / 50)
    np.testing.assert_allclose(c.fraction_inside_per_component, [1 - 1 / 25, 1 - 1 / 25])
    assert c.trajectories_inside == pytest.approx(3 / 5)
    assert c.worst_excess == pytest.approx(0.3) and c.worst_excess_index == (4, 3, 1)
    assert c.worst_excess_relative == pytest.approx(0.3 / 4) and c.worst_excess_relative_index == (4, 3, 1)
    assert c.fraction_inside_per_time[1] == pytest.approx(1 - 1 / 10)
    assert not c.all_inside
    json.dumps(c.to_dict())


def test_zero_width_violation_and_tolerance(case):
    V, lower, upper = case
    V = V.copy()
    V[0, 0, 0] = 1e-13  # outside the zero-width bound at t = 0
    c = containment(V, lower, upper)
    assert c.n_outside == 1 and c.worst_excess_relative == np.inf
    V[0, 0, 0] = 0.0
    V[1, 2, 1] = 2.0 * (1 + 1e-12)  # float-level excess: inside with a relative tolerance
    assert containment(V, lower, upper).n_outside == 1
    assert containment(V, lower, upper, rtol=1e-9).n_outside == 0


def test_all_failed_and_bad_input(case):
    V, lower, upper = case
    c = containment(np.full_like(V, np.nan), lower, upper)
    assert c.n_failed == 6 and c.n_points == 0 and np.isnan(c.fraction_inside)
    with pytest.raises(ValueError, match="expected V"):
        containment(V[0], lower, upper)
    with pytest.raises(ValueError, match="finite"):
        containment(V, lower * np.nan, upper)


def test_blockwise_accumulation_equals_the_whole_array():
    from sts_core.validation import ContainmentAccumulator

    rng = np.random.default_rng(5)
    T, n_out = 7, 3
    lower, upper = -np.ones((T, n_out)), np.ones((T, n_out))
    upper[2, 1] = lower[2, 1]  # a zero width: relative excess inf there
    V = rng.normal(scale=0.6, size=(53, T, n_out))
    V[[4, 40]] = np.nan  # failed samples in two blocks
    whole = containment(V, lower, upper, rtol=1e-3, names=["a", "b", "c"]).to_dict()
    acc = ContainmentAccumulator(lower, upper, rtol=1e-3, names=["a", "b", "c"])
    for s in range(0, 53, 10):
        acc.add(V[s:s + 10], start=s)
    assert acc.result().to_dict() == whole
    assert whole["n_outside"] > 0 and whole["n_failed"] == 2
    outside = np.flatnonzero(np.any((V < lower - 1e-3) | (V > upper + 1e-3), axis=(1, 2)) & np.all(np.isfinite(V), axis=(1, 2)))
    np.testing.assert_array_equal(acc.outside_sample_indices(), outside)


@pytest.mark.parametrize("seed", [0, 1])
def test_containment_equals_array_operations_on_random_values(seed):
    """The compiled pass against a transcription in array operations: per-(t, i) counts, leaving samples,
    the hull, and the worst excess and worst relative excess with where they are (the first in (sample,
    t, i) order on a tie), on random values with failed rows, zero widths and a tie."""
    rng = np.random.default_rng(seed)
    T, m, n, rtol, atol = 30, 5, 200, 1e-3, 1e-4
    lower = rng.normal(size=(T, m))
    upper = lower + rng.uniform(0, 2, size=(T, m))
    zero = rng.uniform(size=(T, m)) < 0.1
    upper[zero] = lower[zero]
    V = rng.uniform(lower - 0.2, upper + 0.2, size=(n, T, m))
    V[[3, 90]] = np.nan
    V[[10, 11], 4, 2] = upper[4, 2] + 5.0  # the same largest excess twice: sample 10's counts
    c = containment(V, lower, upper, rtol=rtol, atol=atol)

    ok = np.all(np.isfinite(V), axis=(1, 2))
    Vv, idx = V[ok], np.flatnonzero(ok)
    tol = atol + rtol * np.maximum(np.abs(lower), np.abs(upper))
    beyond = np.fmax(Vv - (upper + tol), (lower - tol) - Vv)
    out = beyond > 0
    width = upper - lower
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(out, np.where(width != 0, beyond / width, np.inf), 0.0)
    a = np.where(out, beyond, 0.0)
    s, t, i = np.unravel_index(np.argmax(a), a.shape)
    sr, tr, ir = np.unravel_index(np.argmax(rel), rel.shape)
    assert (c.worst_excess, c.worst_excess_index) == (a[s, t, i], (idx[s], t, i)) and idx[s] == 10
    assert (c.worst_excess_relative, c.worst_excess_relative_index) == (rel[sr, tr, ir], (idx[sr], tr, ir))
    assert c.n_outside == out.sum() and c.n_failed == 2 and c.n_points == Vv.size
    np.testing.assert_array_equal(c.fraction_inside_per_time, 1 - out.sum(axis=(0, 2)) / (len(Vv) * m))
    np.testing.assert_array_equal(c.fraction_inside_per_component, 1 - out.sum(axis=(0, 1)) / (len(Vv) * T))
    assert c.trajectories_inside == 1 - out.any(axis=(1, 2)).sum() / len(Vv)
    hull = Vv.max(axis=0) - Vv.min(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.testing.assert_array_equal(c.width_ratio_max, np.nanmax(np.where(hull > 0, width / hull, np.nan), axis=0))
