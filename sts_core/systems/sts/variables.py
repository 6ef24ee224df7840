"""The STS model's variables without the model: names and units of its state, inputs and outputs, gravity,
and the mass moments k0…k3, for the modules that run (the symbolic model, :mod:`.model`, is for
code generation only)."""

from __future__ import annotations

GRAVITY = 9.81  # m/s², as in the paper

STATE_NAMES = ("theta1", "theta2", "theta3", "dtheta1", "dtheta2", "dtheta3")
STATE_UNITS = ("rad",) * 3 + ("rad/s",) * 3
INPUT_NAMES = ("tau_h", "tau_s", "F_x", "F_y")
INPUT_UNITS = ("N m", "N m", "N", "N")
OUTPUT_NAMES = ("xCoM", "yCoM", "dxCoM", "dyCoM")
OUTPUT_UNITS = ("m", "m", "m/s", "m/s")


def mass_moments(p):
    """k0 = 1/(m1+m2+m3), k1 = lc1 m1 + l1 (m2+m3), k2 = lc2 m2 + l2 m3, k3 = lc3 m3 (paper, before `eq:EulerLagrange`).

    Plain arithmetic, so it serves sympy symbols and NumPy arrays (columns of p) alike.
    """
    m1, m2, m3, _, _, _, l1, l2, _, lc1, lc2, lc3 = p
    return (1 / (m1 + m2 + m3), lc1 * m1 + l1 * m2 + l1 * m3, lc2 * m2 + l2 * m3, lc3 * m3)
