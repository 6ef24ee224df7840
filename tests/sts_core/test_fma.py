import numpy as np
from numba import njit

from sts_core.fma import fma


@njit(cache=False)
def _fused(a, b, c):
    return fma(a, b, c)


def test_fma_rounds_once():
    """(1 + 2⁻³⁰)² − (1 + 2⁻²⁹) = 2⁻⁶⁰ exactly; a product then a sum rounds it away to 0."""
    a, c = 1.0 + 2.0**-30, -(1.0 + 2.0**-29)
    assert a * a + c == 0.0
    assert _fused(a, a, c) == 2.0**-60


def test_fma_agrees_with_exact_arithmetic_on_random_operands():
    from fractions import Fraction

    rng = np.random.default_rng(3)
    for a, b, c in rng.normal(size=(200, 3)) * np.array([1.0, 1e3, 1e-2]):
        exact = Fraction(a) * Fraction(b) + Fraction(c)
        assert _fused(a, b, c) == float(exact)  # float(Fraction) rounds to nearest: one rounding
