"""The three-link model, written once as the paper prints it (`eq:EulerLagrange`, `eq:zeta`).

The closed forms of M(θ,p), F(θ,θ̇,p), A_τ(θ,p) and the CoM map ζ(x,p) are typed here as sympy
expressions, exactly as printed in the paper. Every numeric function of the package (dynamics, its
exact Jacobians, ζ and its Jacobians; the numba kernels) is printed from these expressions by
symbolic differentiation and common-subexpression elimination (:mod:`.codegen`,
:mod:`.closed_forms`), so each formula exists in one place. Nothing imports this module at run time.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .variables import GRAVITY, mass_moments


@dataclass(frozen=True)
class Symbols:
    theta: tuple[sp.Symbol, ...]
    dtheta: tuple[sp.Symbol, ...]
    p: tuple[sp.Symbol, ...]
    u: tuple[sp.Symbol, ...]
    ddtheta: tuple[sp.Symbol, ...]


def symbols() -> Symbols:
    return Symbols(
        theta=sp.symbols("theta1:4", real=True),
        dtheta=sp.symbols("dtheta1:4", real=True),
        p=sp.symbols("m1:4 I1:4 l1:4 lc1:4", positive=True),
        u=sp.symbols("tau_h tau_s F_x F_y", real=True),
        ddtheta=sp.symbols("ddtheta1:4", real=True),
    )


def _trig(theta):
    t1, t2, t3 = theta
    c = {"1": sp.cos(t1), "2": sp.cos(t2), "3": sp.cos(t3), "12": sp.cos(t1 + t2),
         "23": sp.cos(t2 + t3), "123": sp.cos(t1 + t2 + t3)}
    s = {"1": sp.sin(t1), "2": sp.sin(t2), "3": sp.sin(t3), "12": sp.sin(t1 + t2),
         "23": sp.sin(t2 + t3), "123": sp.sin(t1 + t2 + t3)}
    return c, s


def mass_matrix(theta, p) -> sp.Matrix:
    """M(θ,p) of `eq:EulerLagrange`, entries as printed."""
    m1, m2, m3, I1, I2, I3, l1, l2, l3, lc1, lc2, lc3 = p
    c, _ = _trig(theta)
    M11 = (I1 + I2 + I3 + lc1**2 * m1 + m2 * (l1**2 + 2 * l1 * lc2 * c["2"] + lc2**2)
           + m3 * (l1**2 + 2 * l1 * l2 * c["2"] + 2 * l1 * lc3 * c["23"] + l2**2 + 2 * l2 * lc3 * c["3"] + lc3**2))
    M12 = (I2 + I3 + lc2 * m2 * (l1 * c["2"] + lc2)
           + m3 * (l1 * l2 * c["2"] + l1 * lc3 * c["23"] + l2**2 + 2 * l2 * lc3 * c["3"] + lc3**2))
    M13 = I3 + lc3 * m3 * (l1 * c["23"] + l2 * c["3"] + lc3)
    M22 = I2 + I3 + lc2**2 * m2 + m3 * (l2**2 + 2 * l2 * lc3 * c["3"] + lc3**2)
    M23 = I3 + lc3 * m3 * (l2 * c["3"] + lc3)
    M33 = I3 + lc3**2 * m3
    return sp.Matrix([[M11, M12, M13], [M12, M22, M23], [M13, M23, M33]])


def force_vector(theta, dtheta, p) -> sp.Matrix:
    """F(θ,θ̇,p) = Ω(θ,p)[θ̇1²; (θ̇1+θ̇2)²; (θ̇1+θ̇2+θ̇3)²] + g[...] of `eq:EulerLagrange`, as printed."""
    l1, l2 = p[6], p[7]
    _, k1, k2, k3 = mass_moments(p)
    c, s = _trig(theta)
    omega = sp.Matrix([
        [l1 * (k2 * s["2"] + k3 * s["23"]), -k2 * l1 * s["2"] + k3 * l2 * s["3"], -k3 * (l1 * s["23"] + l2 * s["3"])],
        [l1 * (k2 * s["2"] + k3 * s["23"]), k3 * l2 * s["3"], -k3 * l2 * s["3"]],
        [l1 * k3 * s["23"], k3 * l2 * s["3"], 0],
    ])
    w1, w2, w3 = dtheta
    squares = sp.Matrix([w1**2, (w1 + w2) ** 2, (w1 + w2 + w3) ** 2])
    gravity = GRAVITY * sp.Matrix([
        k1 * c["1"] + k2 * c["12"] + k3 * c["123"],
        k2 * c["12"] + k3 * c["123"],
        k3 * c["123"],
    ])
    return omega * squares + gravity


def input_matrix(theta, p) -> sp.Matrix:
    """A_τ(θ,p) of `eq:EulerLagrange`, the generalised force matrix for u = [τh, τs, Fx, Fy]."""
    l1, l2, l3 = p[6], p[7], p[8]
    c, s = _trig(theta)
    return sp.Matrix([
        [0, -1, -l1 * s["1"] - l2 * s["12"] - l3 * s["123"], l1 * c["1"] + l2 * c["12"] + l3 * c["123"]],
        [0, -1, -l2 * s["12"] - l3 * s["123"], l2 * c["12"] + l3 * c["123"]],
        [1, -1, -l3 * s["123"], l3 * c["123"]],
    ])


def com_map(theta, dtheta, p) -> sp.Matrix:
    """ζ(x,p) = [xCoM, yCoM, ẋCoM, ẏCoM] of `eq:zeta`, as printed."""
    k0, k1, k2, k3 = mass_moments(p)
    c, s = _trig(theta)
    w1, w2, w3 = dtheta
    x_com = k0 * (k1 * c["1"] + k2 * c["12"] + k3 * c["123"])
    y_com = k0 * (k1 * s["1"] + k2 * s["12"] + k3 * s["123"])
    dx_com = -w1 * y_com - w2 * k0 * (k2 * s["12"] + k3 * s["123"]) - w3 * k0 * k3 * s["123"]
    dy_com = w1 * x_com + w2 * k0 * (k2 * c["12"] + k3 * c["123"]) + w3 * k0 * k3 * c["123"]
    return sp.Matrix([x_com, y_com, dx_com, dy_com])
