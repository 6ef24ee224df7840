r"""Rest-to-rest motion plan in z = [θ2, xCoM, yCoM] (`eq:MotionPlanning`) and its map h back to
the joints (`eq:z2theta`).

Derivation of h (not printed in the paper). Write e(β) = [cos β, sin β] and the absolute link
angles β1 = θ1, β12 = θ1+θ2, β123 = θ1+θ2+θ3. By `eq:zeta`, with the mass moments k0…k3,

    c := [xCoM, yCoM]/k0 = k1 e(θ1) + k2 e(θ1+θ2) + k3 e(θ1+θ2+θ3).

For a given θ2 the first two terms are one rotated vector, k1 e(θ1) + k2 e(θ1+θ2) = ρ e(θ1+α), with
ρ = |k1 + k2 e^{iθ2}| and α = atan2(k2 sin θ2, k1 + k2 cos θ2). So c is the tip of a two-link arm
with lengths ρ and k3 and absolute angles β = θ1+α and β + γ, where γ = θ2 + θ3 − α:

    cos γ = (|c|² − ρ² − k3²) / (2 ρ k3),          γ = σ arccos(cos γ),
    β = atan2(c_y, c_x) − atan2(k3 sin γ, ρ + k3 cos γ),
    θ1 = β − α,   θ3 = γ + α − θ2.

σ = ±1 picks the branch; it is the sign of γ at the start pose x(t0) (σ = +1 for the paper's
[90°, −90°, 90°]), so the plan starts exactly at x(t0) and stays on one continuous branch. The arm
is singular where sin γ = 0 (|cos γ| = 1: the CoM at the edge of its reach, e.g. the straight
vertical posture θ2 = θ3 = 0); a plan that reaches it is refused.

Velocities and accelerations: z(θ) = [θ2, CoM(θ)] has Jacobian J(θ) with first row [0, 1, 0] and
CoM rows ∂CoM/∂θ, which are the θ̇-columns of ∂[ẋCoM, ẏCoM]/∂θ̇ in `eq:dzetadx`. Then
θ̇ = J⁻¹ ż and θ̈ = J⁻¹(z̈ − J̇θ̇), where J̇θ̇ = (∂[ẋCoM, ẏCoM]/∂θ) θ̇ (the θ-columns of the same
Jacobian, contracted with θ̇), and det J = −k0² ρ k3 sin γ vanishes exactly at the singularity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .com import zeta_and_jacobians
from .variables import mass_moments

_MIN_SIN_GAMMA = 1e-6


def cubic_blend(t: np.ndarray, tf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Θ(t, tf) = −2t³/tf³ + 3t²/tf² and its first two time derivatives (paper, `eq:MotionPlanning`)."""
    t = np.asarray(t, dtype=float)
    s = t / tf
    return -2 * s**3 + 3 * s**2, (-6 * s**2 + 6 * s) / tf, (-12 * s + 6) / tf**2


@dataclass(frozen=True, eq=False)
class MotionPlan:
    """The rest-to-rest plan ẑ(t) from z(x(t0), p̂) to z_f over [0, tf], mapped to θ̂ by h.

    ``z_final`` = [θ2(tf) (rad), xCoM(tf) (m), yCoM(tf) (m)].
    """

    theta0: np.ndarray
    z_final: np.ndarray
    tf: float
    p_hat: np.ndarray

    def __post_init__(self) -> None:
        theta0 = np.asarray(self.theta0, dtype=float)
        z_final = np.asarray(self.z_final, dtype=float)
        if theta0.shape != (3,) or not np.all(np.isfinite(theta0)):
            raise ValueError(f"x0: initial joint angles must be 3 finite numbers, got {theta0}")
        if z_final.shape != (3,) or not np.all(np.isfinite(z_final)):
            raise ValueError(f"final_pose: expected finite [theta2, xCoM, yCoM], got {z_final}")
        if not (np.isfinite(self.tf) and self.tf > 0):
            raise ValueError(f"tf: final time must be positive and finite, got {self.tf}")
        object.__setattr__(self, "theta0", theta0)
        object.__setattr__(self, "z_final", z_final)
        object.__setattr__(self, "p_hat", np.asarray(self.p_hat, dtype=float))
        x0 = np.concatenate([theta0, np.zeros(3)])
        y0 = zeta_and_jacobians(x0, self.p_hat)[0]
        object.__setattr__(self, "z0", np.array([theta0[1], y0[0], y0[1]]))
        sigma = 1.0 if self._gamma(theta0) >= 0 else -1.0
        object.__setattr__(self, "branch", sigma)
        # The whole plan must stay on its branch, away from the singular posture: check it densely.
        grid = np.linspace(0.0, self.tf, 2001)
        z, _, _ = self.z(grid)
        cos_gamma = self._cos_gamma(z)
        bad = np.flatnonzero(np.sqrt(np.clip(1 - cos_gamma**2, 0, None)) < _MIN_SIN_GAMMA)
        if bad.size:
            k = bad[0]
            raise ValueError(
                f"final_pose: the plan from z0 = {self.z0.round(4).tolist()} to {z_final.round(4).tolist()} "
                f"leaves the reach of the legs or passes the singular straight posture at t = {grid[k]:.3f} s "
                f"(cos γ = {cos_gamma[k]:.6f}; |cos γ| must stay below 1)")

    def _moments(self):
        return mass_moments(self.p_hat)

    def _rho_alpha(self, theta2):
        _, k1, k2, _ = self._moments()
        return np.hypot(k1 + k2 * np.cos(theta2), k2 * np.sin(theta2)), np.arctan2(k2 * np.sin(theta2), k1 + k2 * np.cos(theta2))

    def _gamma(self, theta):
        _, alpha = self._rho_alpha(theta[1])
        return np.angle(np.exp(1j * (theta[1] + theta[2] - alpha)))

    def _cos_gamma(self, z):
        k0, _, _, k3 = self._moments()
        rho, _ = self._rho_alpha(z[..., 0])
        c2 = (z[..., 1] ** 2 + z[..., 2] ** 2) / k0**2
        return (c2 - rho**2 - k3**2) / (2 * rho * k3)

    def z(self, t: np.ndarray):
        """ẑ(t), ż(t), z̈(t) of `eq:MotionPlanning`, each shape (..., 3)."""
        s, ds, dds = cubic_blend(t, self.tf)
        dz = self.z_final - self.z0
        return self.z0 + s[..., None] * dz, ds[..., None] * dz, dds[..., None] * dz

    def joints(self, t: np.ndarray):
        """h of `eq:z2theta`: θ̂(t), θ̂̇(t), θ̂̈(t), each shape (..., 3)."""
        z, dz, ddz = self.z(t)
        k0, _, _, k3 = self._moments()
        rho, alpha = self._rho_alpha(z[..., 0])
        gamma = self.branch * np.arccos(np.clip(self._cos_gamma(z), -1.0, 1.0))
        beta = np.arctan2(z[..., 2], z[..., 1]) - np.arctan2(k3 * np.sin(gamma), rho + k3 * np.cos(gamma))
        theta1 = beta - alpha
        theta1 = self.theta0[0] + np.angle(np.exp(1j * (theta1 - self.theta0[0])))
        theta = np.stack([theta1, z[..., 0], gamma + alpha - z[..., 0]], axis=-1)
        x = np.concatenate([theta, np.zeros_like(theta)], axis=-1)
        _, dzeta_dx, _ = zeta_and_jacobians(x, self.p_hat)
        J = np.zeros(theta.shape + (3,))
        J[..., 0, 1] = 1.0
        J[..., 1:, :] = dzeta_dx[..., 2:4, 3:6]
        dtheta = np.linalg.solve(J, dz[..., None])[..., 0]
        x = np.concatenate([theta, dtheta], axis=-1)
        _, dzeta_dx, _ = zeta_and_jacobians(x, self.p_hat)
        Jdot_dtheta = np.zeros_like(theta)
        Jdot_dtheta[..., 1:] = np.einsum("...ij,...j->...i", dzeta_dx[..., 2:4, 0:3], dtheta)
        ddtheta = np.linalg.solve(J, (ddz - Jdot_dtheta)[..., None])[..., 0]
        return theta, dtheta, ddtheta

    def state(self, t: np.ndarray) -> np.ndarray:
        """x̂(t) = [θ̂; θ̂̇], shape (..., 6)."""
        theta, dtheta, _ = self.joints(t)
        return np.concatenate([theta, dtheta], axis=-1)
