import numpy as np
import pytest

from sts_core.hermite import HermiteTable, coefficients, interval_index


def _nodes(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(np.concatenate([[0.0], rng.exponential(1.0, 300) * rng.choice([1e-6, 1.0], 300)]))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_interval_is_the_same_from_any_guess(seed):
    """Galloping from a guess finds the bisection's interval: the largest k with nodes[k] <= t, clamped to the
    first and last interval, for times before, at, between and after the nodes."""
    nodes = _nodes(seed)
    rng = np.random.default_rng(seed + 10)
    times = np.concatenate([nodes, rng.uniform(nodes[0] - 5, nodes[-1] + 5, 2000), np.nextafter(nodes, -np.inf)])
    expected = np.clip(np.searchsorted(nodes, times, side="right") - 1, 0, len(nodes) - 2)
    for guess in (0, len(nodes) - 2, 137):
        found = np.array([interval_index(nodes, t, guess) for t in times])
        np.testing.assert_array_equal(found, expected)
    found = np.array([interval_index(nodes, t, g) for t, g in zip(times, rng.integers(0, len(nodes) - 1, times.size))])
    np.testing.assert_array_equal(found, expected)


def test_rows_in_any_order_are_the_cubic_on_each_interval():
    """rows(t) (each time's search starting from the previous time's interval) is the Hermite cubic of its
    interval, whatever the order of the times: the same bits as the times one at a time."""
    nodes = _nodes(2)[:50]
    rng = np.random.default_rng(3)
    v, d = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    table = HermiteTable(nodes, coefficients(np.diff(nodes), v[:-1], v[1:], d[:-1], d[1:]))
    np.testing.assert_allclose(table.rows(nodes[:-1]), v[:-1], rtol=0, atol=1e-12)  # the values at the nodes
    times = rng.permutation(np.concatenate([rng.uniform(nodes[0], nodes[-1], 400), nodes]))
    one_by_one = np.concatenate([table.rows(np.array([t])) for t in times])
    np.testing.assert_array_equal(table.rows(times), one_by_one)
