"""CORA's damped pendulum (TUMcps/CORA, models/Cora/pendulum.m) swinging from 120° to 30° along a quintic,
under PD control plus the nominal plant's inverse dynamics; mass, rod length and friction uncertain."""
from math import radians

title = ("damped pendulum (CORA benchmark) swinging 120° → 30° under PD + nominal feed-forward, uncertain mass, "
         "rod length and friction")
states = {"theta": "rad", "omega": "rad/s"}
parameters = {"m": (0.5, 0.4, 0.6, "kg"), "L": (0.2, 0.18, 0.22, "m"), "mu": (0.5, 0.25, 0.75, "1/s")}
inputs = {"tau": "N m"}
outputs = {"xb": "m", "yb": "m", "vxb": "m/s", "vyb": "m/s"}
x0 = {"theta": radians(120.0), "omega": 0.0}
time = (0.0, 2.0, 0.01)
long_names = {"theta": "angle of the rod from the downward vertical", "omega": "angular velocity of the rod",
              "m": "mass of the bob", "L": "length of the rod (pivot to bob)",
              "mu": "viscous friction coefficient per unit inertia",
              "tau": "torque at the pivot (PD plus nominal inverse-dynamics feed-forward)",
              "xb": "horizontal position of the bob", "yb": "vertical position of the bob (pivot at 0, up positive)",
              "vxb": "horizontal velocity of the bob", "vyb": "vertical velocity of the bob"}
display = {"theta": ("deg", 57.29577951308232), "omega": ("deg/s", 57.29577951308232),
           **{y: (u, 100.0) for y, u in (("xb", "cm"), ("yb", "cm"), ("vxb", "cm/s"), ("vyb", "cm/s"))}}

G = 9.81                                            # m/s², as CORA's model
M, L, MU = 0.5, 0.2, 0.5                            # the plant the controller is designed on (p̂)
THETA0, THETAF, T_MOVE = radians(120.0), radians(30.0), 1.0
J = M * L * L
design = {"omega_c": (10.0, 2.0, 40.0, "rad/s"),   # the tracking error's natural frequency and damping
          "zeta_c": (0.7, 0.2, 2.0)}               # (Kp = J ωc², Kd = 2 ζc ωc J): what compare and tune vary


def reference(t, m):
    """θr, θ̇r, θ̈r: the quintic rest-to-rest swing σ = 10 s³ − 15 s⁴ + 6 s⁵, s = t / T_MOVE, then the hold."""
    s, d = m.clip(t / T_MOVE, 0.0, 1.0), THETAF - THETA0
    return (THETA0 + d * s**3 * (10.0 - 15.0 * s + 6.0 * s**2), d * 30.0 * s**2 * (1.0 - s) ** 2 / T_MOVE,
            d * 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / T_MOVE**2)


def control(t, x, p, m, d):                         # τ = τ_ff − Kp (θ − θr) − Kd (θ̇ − θ̇r), knowing only p̂
    theta_r, omega_r, alpha_r = reference(t, m)
    feed_forward = J * (alpha_r + MU * omega_r) + M * G * L * m.sin(theta_r)
    kp, kd = J * d.omega_c**2, 2.0 * d.zeta_c * d.omega_c * J
    return {"tau": feed_forward - kp * (x.theta - theta_r) - kd * (x.omega - omega_r)}


def dynamics(t, x, u, p, m):                        # θ̈ = −μ θ̇ − (g/L) sin θ + τ / (m L²)
    return {"theta": x.omega, "omega": -p.mu * x.omega - G / p.L * m.sin(x.theta) + u.tau / (p.m * p.L**2)}


def output(t, x, u, p, m):                          # the bob's position and velocity
    s, c = m.sin(x.theta), m.cos(x.theta)
    return {"xb": p.L * s, "yb": -p.L * c, "vxb": p.L * x.omega * c, "vyb": p.L * x.omega * s}
