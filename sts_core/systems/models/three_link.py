"""A planar three-link arm reaching up along a planned motion, under the finite-horizon LQR that sts-reach
designs along it: the masses at the links' ends, the payload and the shoulder's start are uncertain."""
from math import radians

title = "three-link planar arm reaching up, finite-horizon LQR designed along the nominal motion"
states = {"phi1": "rad", "phi2": "rad", "phi3": "rad", "w1": "rad/s", "w2": "rad/s", "w3": "rad/s"}
parameters = {"m1": (2.0, 1.8, 2.2, "kg"), "m2": (1.5, 1.35, 1.65, "kg"), "m3": (1.0, 0.9, 1.1, "kg"),
              "load": (0.5, 0.0, 1.0, "kg"), "phi10": (radians(-60), radians(-61), radians(-59), "rad")}
inputs = {"tau1": "N m", "tau2": "N m", "tau3": "N m"}
outputs = {"x_tip": "m", "y_tip": "m"}
time = (0.0, 2.5, 0.01)
display = {s: ("deg", 57.29577951308232) for s in ("phi1", "phi2", "phi3")}
display.update({s: ("deg/s", 57.29577951308232) for s in ("w1", "w2", "w3")})
lqr = {"Q": [100.0, 100.0, 100.0, 1.0, 1.0, 1.0], "R": [0.1, 0.1, 0.1], "S": [1000.0, 1000.0, 1000.0, 10.0, 10.0, 10.0]}
requirements = [{"name": "tip reaches 0.75 m", "signal": "y_tip", "lower": 0.75, "at": "tf"},
                {"name": "shoulder within 1 deg of the plan at tf", "signal": "phi1", "relative": "reference",
                 "lower": -1.0, "upper": 1.0, "unit": "deg", "at": "tf"}]

L, G = (0.4, 0.35, 0.25), 9.81
START, END, T_MOVE = [radians(a) for a in (-60, 30, 80)], [radians(a) for a in (60, 90, 100)], 2.0
NOMINAL = (2.0, 1.5, 1.0 + 0.5)  # the masses the plan's torques are computed with


def x0(p, m):
    return {"phi1": p.phi10, "phi2": START[1], "phi3": START[2], "w1": 0.0, "w2": 0.0, "w3": 0.0}


def terms(phi, w, masses, m):
    """M(φ) (3 × 3), the velocity terms c and gravity g of the chain with point masses at the links' ends."""
    mu = [[sum(masses[max(i, j):]) for j in range(3)] for i in range(3)]
    M = [[mu[i][j] * L[i] * L[j] * m.cos(phi[i] - phi[j]) for j in range(3)] for i in range(3)]
    c = [sum(mu[i][j] * L[i] * L[j] * m.sin(phi[i] - phi[j]) * w[j] ** 2 for j in range(3)) for i in range(3)]
    g = [sum(masses[i:]) * G * L[i] * m.cos(phi[i]) for i in range(3)]
    return M, c, g


def plan(t, m):
    s = m.clip(t / T_MOVE, 0.0, 1.0)
    b, db, ddb = 3 * s**2 - 2 * s**3, (6 * s - 6 * s**2) / T_MOVE, (6 - 12 * s) / T_MOVE**2
    ddb = m.where(t < T_MOVE, ddb, 0.0)
    return ([a + (e - a) * b for a, e in zip(START, END)], [(e - a) * db for a, e in zip(START, END)],
            [(e - a) * ddb for a, e in zip(START, END)])


def nominal_input(t, m):
    """The joint torques of the plan by inverse dynamics at the nominal masses."""
    phi, w, a = plan(t, m)
    M, c, g = terms(phi, w, NOMINAL, m)
    Q = [sum(M[i][j] * a[j] for j in range(3)) + c[i] + g[i] for i in range(3)]
    return {"tau1": Q[0] + Q[1] + Q[2], "tau2": Q[1] + Q[2], "tau3": Q[2]}  # Q = (τ1 − τ2, τ2 − τ3, τ3)


def dynamics(t, x, u, p, m):
    phi, w = (x.phi1, x.phi2, x.phi3), (x.w1, x.w2, x.w3)
    M, c, g = terms(phi, w, (p.m1, p.m2, p.m3 + p.load), m)
    Q = (u.tau1 - u.tau2, u.tau2 - u.tau3, u.tau3)
    a = m.solve(M, [Q[i] - c[i] - g[i] for i in range(3)])
    return {"phi1": x.w1, "phi2": x.w2, "phi3": x.w3, "w1": a[0], "w2": a[1], "w3": a[2]}


def output(t, x, u, p, m):
    phi = (x.phi1, x.phi2, x.phi3)
    return {"x_tip": sum(L[i] * m.cos(phi[i]) for i in range(3)), "y_tip": sum(L[i] * m.sin(phi[i]) for i in range(3))}
