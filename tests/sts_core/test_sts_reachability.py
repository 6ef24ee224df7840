"""The reachability engine on the STS closed loop, with small sample counts (the paper uses 500 + 500).

x, y and u over-approximations by Proposition 1 from sampled bounds of S^x, S^y = ∂ζ/∂x S^x + ∂ζ/∂p
(`eq:sensitivity y`) and S^u = −K_LQR S^x (`eq:sensitivity u reduced`); every distinct vertex
simulated once; validation with a second, different Latin hypercube; the box corners as a harder
test of the sampled bounds (reported, not required to pass: falsification is what addresses them).
"""

import numpy as np
import pytest

from sts_core.bounds import sampled_bounds
from sts_core.requirements import bounds_margin, merge_specs, parse_requirements
from sts_core.systems.sts.claims import claims_table, headline_claims
from sts_core.systems.sts.configuration import requirements
from sts_core.systems.sts.com import output_sensitivity, zeta
from sts_core.overapprox import over_approximate
from sts_core.parameters import latin_hypercube
from sts_core.systems.sts.problem import paper_problem
from sts_core.sensitivity import integrate
from sts_core.validation import containment

from .toy_systems import serial_numba  # noqa: F401 (fixture)

N_BOUNDS, N_VALIDATION = 24, 24

# Batches of 24–256 samples: one numba thread is as fast here and immune to the OpenMP spin-wait
# slow-downs seen on a shared 2-core machine (see toy_systems.serial_numba).
pytestmark = pytest.mark.usefixtures("serial_numba")


@pytest.fixture(scope="module")
def sts():
    pr = paper_problem()
    cl, t = pr.closed_loop, pr.t_eval
    sched = cl.schedule(t)
    Pb, Ps = latin_hypercube(pr.box, N_BOUNDS, 1), latin_hypercube(pr.box, N_VALIDATION, 2)
    sol_b = integrate(cl, Pb, t, rtol=pr.rtol, atol=pr.atol)
    sol_s = integrate(cl, Ps, t, sensitivities=False, rtol=pr.rtol, atol=pr.atol)
    assert np.all(sol_b.status == 0) and np.all(sol_s.status == 0)

    def simulate(V):
        sol = integrate(cl, V, t, sensitivities=False, rtol=pr.rtol, atol=pr.atol)
        assert np.all(sol.status == 0), f"vertex simulation failed: {np.flatnonzero(sol.status)}"
        return sol.x

    outputs = {
        "x": (sol_b.S_x, simulate, lambda x, p: x),
        "y": (output_sensitivity(sol_b.x, sol_b.S_x, Pb[:, None, :]), lambda V: zeta(simulate(V), V[:, None, :]),
              lambda x, p: zeta(x, p[:, None, :])),
        "u": (cl.input_sensitivity(sched, sol_b.S_x), lambda V: cl.feedback(sched, simulate(V)),
              lambda x, p: cl.feedback(sched, x)),
    }
    oa, mc, bounds = {}, {}, {}
    for name, (S, evaluate, observe) in outputs.items():
        bounds[name] = sampled_bounds(S)
        oa[name] = over_approximate(*bounds[name], pr.box.lower, pr.box.upper, evaluate)
        mc[name] = observe(sol_s.x, Ps)
    return dict(pr=pr, cl=cl, t=t, sched=sched, oa=oa, mc=mc, bounds=bounds, observe=outputs)


@pytest.mark.parametrize("name", ["x", "y", "u"])
def test_each_distinct_vertex_is_simulated_once(sts, name):
    oa = sts["oa"][name]
    n_out = {"x": 6, "y": 4, "u": 4}[name]
    assert oa.n_naive == 2 * n_out * sts["t"].size
    # the authors report ~130 distinct of 2·6·351 for x with 500 samples; 24 samples give a few more
    assert oa.n_vertices < 0.1 * oa.n_naive, (oa.n_vertices, oa.n_naive)
    box = sts["pr"].box
    assert np.all((oa.vertices == box.lower) | (oa.vertices == box.upper))
    assert 0 < oa.tight.sum() < oa.tight.size  # t0 is tight (every width 0); the compensation acts later


@pytest.mark.parametrize("name", ["x", "y", "u"])
def test_validation_trajectories_inside(sts, name):
    oa, V = sts["oa"][name], sts["mc"][name]
    c = containment(V, oa.lower, oa.upper)
    assert c.n_failed == 0 and not oa.inverted.any()
    assert c.all_inside, (f"{name}: {c.n_outside} of {c.n_points} points outside; worst {c.worst_excess:.3g} "
                          f"({c.worst_excess_relative:.3g} of the bound width) at (sample, t, i) = {c.worst_excess_index}")
    assert np.all(c.width_ratio_median >= 1.0)
    assert np.all(c.width_ratio_max < 10.0), c.width_ratio_max  # conservative, not vacuous


def test_reference_inside_and_initial_sets(sts):
    oa, t, cl, pr = sts["oa"], sts["t"], sts["cl"], sts["pr"]
    x_hat, u_hat, _ = sts["sched"]
    y_hat = zeta(x_hat, pr.box.nominal)
    for name, ref in (("x", x_hat), ("y", y_hat), ("u", u_hat)):
        tol = 1e-6 * np.maximum(1.0, np.abs(ref))  # the reference is tracked to integration accuracy
        assert np.all(oa[name].lower <= ref + tol) and np.all(ref - tol <= oa[name].upper), name
    # a single initial state: x and the CoM velocity have zero-width sets at t0, the CoM position not
    np.testing.assert_allclose(oa["x"].lower[0], cl.x0, atol=1e-12)
    np.testing.assert_allclose(oa["x"].upper[0], cl.x0, atol=1e-12)
    np.testing.assert_allclose(oa["y"].upper[0, 2:] - oa["y"].lower[0, 2:], 0.0, atol=1e-12)
    assert np.all(oa["y"].upper[0, :2] - oa["y"].lower[0, :2] > 1e-3)
    assert oa["x"].tight[0]


def test_box_corners_before_falsification(sts):
    """Every 16th of the 4096 box corners (256, deterministic): the sampled bounds hold most of their
    points but not all, which is what the refinement (falsification) is for."""
    pr, t = sts["pr"], sts["t"]
    P = pr.box.corners()[::16]
    sol = integrate(sts["cl"], P, t, sensitivities=False, rtol=pr.rtol, atol=pr.atol)
    assert np.all(sol.status == 0)
    leaving = 0
    for name in ("x", "y", "u"):
        oa = sts["oa"][name]
        c = containment(sts["observe"][name][2](sol.x, P), oa.lower, oa.upper)
        assert c.n_failed == 0 and c.n_points == len(P) * t.size * oa.lower.shape[1]
        assert c.fraction_inside > 0.9, (name, c.fraction_inside)
        # where a corner leaves, it leaves by a part of the bound width, not by orders of magnitude
        assert c.n_outside == 0 or 0 < c.worst_excess_relative < 10, (name, c.worst_excess_relative)
        leaving += c.n_outside
    assert leaving > 0, "24 samples bound every corner: the corners would not be a harder test"


def test_headline_claims_run_on_the_model(sts):
    """The shipped path (the STS description's claims) on real bounds: what must hold holds, and the
    same bounds made to violate a claim fail it."""
    from sts_core.systems.sts.plugin import description

    oa, pr = sts["oa"], sts["pr"]
    desc = description(pr)
    contained = {k: containment(sts["mc"][k], oa[k].lower, oa[k].upper).to_dict() for k in oa}
    bounds = {f"{k}_{side}": getattr(oa[k], side) for k in oa for side in ("lower", "upper")}

    def claims(**changed):
        b = {**bounds, **changed}
        rows = desc.claims(sts["t"], *(b[f"{k}_{side}"] for k in "xyu" for side in ("lower", "upper")),
                           desc.reference, containment=contained)
        return {r.claim.split(" [")[0]: r for r in rows}

    by = claims()
    assert len(by) == 10 and claims_table(list(by.values())).count("\n") == 11
    for key in ("initial CoM (xCoM, yCoM) of the reference", "CoM velocity reference at t = 1.75 s",
                *(f"every validation trajectory inside its {k} bounds" for k in "xyu")):
        assert by[key].holds, by[key]
    # the paper's statements about the motion are the system's requirements, answered on the same bounds
    reqs = {r.name: r for r in parse_requirements(merge_specs(requirements(), []), desc)}
    stacked = {side: np.concatenate([bounds[f"{k}_{side}"] for k in "xyu"], axis=1) for side in ("lower", "upper")}
    ref = np.concatenate([desc.reference[f"{k}_hat"] for k in "xyu"], axis=1)

    def margin(name, lower=stacked["lower"], upper=stacked["upper"]):
        return bounds_margin(reqs[name], lower, upper, ref, sts["t"])

    assert margin("theta2 never positive")[0] == pytest.approx(-np.rad2deg(oa["x"].upper[:, 1].max()))
    assert margin("theta3 never negative")[0] == pytest.approx(np.rad2deg(oa["x"].lower[:, 2].min()))
    assert margin("theta2 never positive")[0] > 3.0 and margin("theta3 never negative")[0] > 9.0
    ref_tf = np.rad2deg(desc.reference["x_hat"][-1, 0])
    assert ref_tf == pytest.approx(90.2136, abs=1e-3)
    lo_tf, up_tf = np.rad2deg(oa["x"].lower[-1, 0]), np.rad2deg(oa["x"].upper[-1, 0])
    assert margin("theta1 upright at tf")[0] == pytest.approx(min(90.5 - up_tf, lo_tf - 89.5))
    assert margin("theta1 within 0.5 deg of the reference at tf")[0] == pytest.approx(
        min(0.5 - (up_tf - ref_tf), (lo_tf - ref_tf) + 0.5))
    u_hat, y_hat = desc.reference["u_hat"], desc.reference["y_hat"]
    fx = float(np.max(np.maximum(oa["u"].upper[:, 2] - u_hat[:, 2], u_hat[:, 2] - oa["u"].lower[:, 2])))
    assert by["Fx bounds up to ±10 N from û"].ours == pytest.approx(fx)
    assert by["Fx bounds up to ±10 N from û"].holds == (abs(fx - 10) <= 2.0)

    # must fail: Fx bounds 12.5 N from û (25 % off the paper's 10 N), θ2 bound above 0, a point outside
    u_lo, u_up = oa["u"].lower.copy(), oa["u"].upper.copy()
    u_up[:, 2] = np.maximum(u_up[:, 2], u_hat[:, 2] + 12.5)
    x_up = oa["x"].upper.copy()
    x_up[100, 1] = np.deg2rad(0.1)
    y_lo = oa["y"].lower.copy()
    y_lo[50, 3] = y_hat[50, 3] - 0.05   # ẏCoM 5 cm/s below the reference: 2.5 × the paper's ±2 cm/s
    bad = claims(u_upper=u_up, u_lower=u_lo, x_upper=x_up, y_lower=y_lo)
    assert not bad["Fx bounds up to ±10 N from û"].holds
    assert bad["Fx bounds up to ±10 N from û"].ours == pytest.approx(max(12.5, fx))
    up = stacked["upper"].copy()
    up[100, 1] = np.deg2rad(0.1)
    assert margin("theta2 never positive", upper=up)[0] == pytest.approx(-0.1)
    assert not bad["ẏCoM bounds up to ±2 cm/s from the reference"].holds
    bad_c = dict(contained, y=containment(sts["mc"]["y"], oa["y"].lower, oa["y"].upper - 0.01))
    rows = desc.claims(sts["t"], *(bounds[f"{k}_{side}"] for k in "xyu" for side in ("lower", "upper")),
                       desc.reference, containment=bad_c)
    assert not next(r for r in rows if r.claim.startswith("every validation trajectory inside its y")).holds
