"""f(x,p,u) = [θ̇; M⁻¹(A_τu − F)] of `eq:EulerLagrange` and its exact Jacobians, batched.

Arrays carry any leading batch shape: x (..., 6), p (..., 12), u (..., 4).
"""

from __future__ import annotations

import numpy as np

from .closed_forms import compiled_dynamics, compiled_dynamics_values


def _columns(*arrays: np.ndarray) -> list[np.ndarray]:
    batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    return [np.broadcast_to(col, batch) for a in arrays for col in np.moveaxis(a, -1, 0)]


def f(x: np.ndarray, p: np.ndarray, u: np.ndarray) -> np.ndarray:
    """ẋ = f(x,p,u), shape (..., 6)."""
    x, p, u = (np.asarray(a, dtype=float) for a in (x, p, u))
    out = compiled_dynamics_values()(*_columns(x, p, u))
    ddtheta = np.linalg.solve(out["M"], out["b"][..., None])[..., 0]
    return np.concatenate([np.broadcast_to(x[..., 3:], ddtheta.shape), ddtheta], axis=-1)


def f_and_jacobians(x: np.ndarray, p: np.ndarray, u: np.ndarray):
    """f(x,p,u) with its exact Jacobians ∂f/∂x (..., 6, 6), ∂f/∂u (..., 6, 4), ∂f/∂p (..., 6, 12)."""
    x, p, u = (np.asarray(a, dtype=float) for a in (x, p, u))
    vals = compiled_dynamics_values()(*_columns(x, p, u))
    M_inv = np.linalg.inv(vals["M"])
    ddtheta = np.einsum("...ij,...j->...i", M_inv, vals["b"])
    jac = compiled_dynamics()(*_columns(x, p, u, ddtheta))
    batch = ddtheta.shape[:-1]
    fx = np.zeros(batch + (6, 6))
    fx[..., 0:3, 3:6] = np.eye(3)
    fx[..., 3:6, :] = M_inv @ jac["dr_dx"]
    fu = np.zeros(batch + (6, 4))
    fu[..., 3:6, :] = M_inv @ jac["A"]
    fp = np.zeros(batch + (6, 12))
    fp[..., 3:6, :] = M_inv @ jac["dr_dp"]
    value = np.concatenate([np.broadcast_to(x[..., 3:], ddtheta.shape), ddtheta], axis=-1)
    return value, fx, fu, fp
