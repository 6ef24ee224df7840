"""The output map y = ζ(x,p) = [xCoM, yCoM, ẋCoM, ẏCoM] (`eq:zeta`) and its Jacobians.

∂ζ/∂x is 4×6 (`eq:dzetadx`) and ∂ζ/∂p is 4×12 (`eq:dzetadp`); so S^y = ∂ζ/∂x S^x + ∂ζ/∂p
(`eq:sensitivity y`) is 4×12 (the paper writes 6×12 once, a typo).
"""

from __future__ import annotations

import numpy as np

from .dynamics import _columns
from .closed_forms import compiled_com_map, compiled_com_values


def zeta(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """y = ζ(x,p), shape (..., 4)."""
    x, p = np.asarray(x, dtype=float), np.asarray(p, dtype=float)
    return compiled_com_values()(*_columns(x, p))["zeta"]


def zeta_and_jacobians(x: np.ndarray, p: np.ndarray):
    """ζ(x,p), ∂ζ/∂x (..., 4, 6), ∂ζ/∂p (..., 4, 12)."""
    x, p = np.asarray(x, dtype=float), np.asarray(p, dtype=float)
    out = compiled_com_map()(*_columns(x, p))
    return out["zeta"], out["dzeta_dx"], out["dzeta_dp"]


def output_sensitivity(x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """S^y = ∂ζ/∂x S^x + ∂ζ/∂p (`eq:sensitivity y`), shape (..., 4, 12)."""
    _, dx, dp = zeta_and_jacobians(x, p)
    return dx @ S_x + dp
