"""Requirements as data (:mod:`sts_core.requirements`): the forms users write, each mistake one line naming
the requirement and the key, the robustness of single trajectories against rtamt (and a loop written here),
the bounds' margin as a guarantee for every trajectory inside them, the verdicts, and the counterexample
search on a function whose only violations lie inside the box."""

import math

import numpy as np
import pytest

from sts_core.description import Components, ProblemDescription
from sts_core.parameters import ParameterBox
from sts_core.requirements import (RequirementError, bounds_margin, gradient, merge_specs, parse_requirement,
                                   parse_requirements, robustness, search_counterexample, tolerance, verdict)

from .toy_systems import AffineSystem

T = 41
t_eval = np.linspace(0.0, 2.0, T)
DEG = 180 / math.pi


def _description() -> ProblemDescription:
    """Two states (theta2 drawn in degrees, v), one output, one input; the maps are never called here."""
    comp = lambda names, units, **kw: Components(names, units, names, **kw)  # noqa: E731
    ref = {"x_hat": np.zeros((T, 2)), "y_hat": np.zeros((T, 1)), "u_hat": np.zeros((T, 1))}
    return ProblemDescription(
        name="toy", title="toy", parameters=comp(("a", "b", "c"), ("1", "1", "1")),
        states=comp(("theta2", "v"), ("rad", "m/s"), scale=(DEG, 1.0), display_units=("deg", "m/s")),
        outputs=comp(("F",), ("N",)), inputs=comp(("tau",), ("N m",)),
        box=ParameterBox(np.array([1.0, 0.0, 2.5]), AffineSystem.lower, AffineSystem.upper, names=("a", "b", "c"),
                         positive=False),
        t_eval=t_eval, system=AffineSystem(), output_map=None, output_sensitivity=None, input_map=None,
        input_sensitivity=None, reference=ref)


DESC = _description()


def test_the_documented_forms_parse_as_written():
    """The issue's TOML table and a model file's dict, with the unit of display: limits kept in the stored unit."""
    r = parse_requirement({"name": "torso never leans back", "signal": "theta2", "upper": 0.0, "always": [0.0, 2.0],
                           "relative": "reference", "unit": "deg"}, DESC)
    assert (r.symbol, r.index, r.operator, r.window, r.relative, r.unit) == ("x", 0, "always", (0.0, 2.0), True, "deg")
    assert r.upper == 0.0 and r.lower is None and r.scale == pytest.approx(DEG)
    r = parse_requirement({"name": "settles", "signal": "theta2", "lower": -0.5, "upper": 0.5, "at": 2.0,
                           "unit": "deg"}, DESC)
    assert r.operator == "at" and r.window == (2.0, 2.0) and r.lower == pytest.approx(math.radians(-0.5))
    r = parse_requirement({"name": "force", "signal": "F", "upper": 15.0, "eventually": (1.0, 2.0)}, DESC)
    assert (r.symbol, r.index, r.unit, r.scale, r.operator) == ("y", 2, "N", 1.0, "eventually")
    r = parse_requirement({"name": "by default always", "signal": "input.tau", "lower": -3}, DESC)
    assert r.operator == "always" and r.window == (0.0, 2.0) and r.index == 3
    assert parse_requirement({"name": "a", "signal": "v", "upper": 1, "at": "tf"}, DESC).window == (2.0, 2.0)
    assert r.text == "input.tau ≥ -3 N m, always in [0, 2] s"


def test_each_mistake_is_one_line_naming_the_requirement_and_the_key_all_at_once():
    specs = [{"name": "a", "signal": "theta9", "upper": 1.0},                      # unknown signal
             {"name": "b", "signal": "v"},                                          # no limit
             {"name": "c", "signal": "v", "upper": 1.0, "always": [0.0, 9.0]},     # window outside the horizon
             {"name": "d", "signal": "theta2", "upper": 1.0, "unit": "cm"},        # a unit that does not fit
             {"name": "e", "signal": "v", "upper": 1.0, "at": 1.234},              # not an output time
             {"name": "f", "signal": "v", "lower": 2.0, "upper": 1.0, "colour": 1},  # lower > upper, unknown key
             {"name": "a", "signal": "v", "upper": 1.0}]                           # the name again
    with pytest.raises(RequirementError) as err:
        parse_requirements([(s, "configuration") for s in specs], DESC)
    lines = str(err.value).splitlines()
    assert lines == [
        "requirement 1 'a': signal: 'theta9' is not a state, output or input of the system (states: theta2, v; "
        "outputs: F; inputs: tau)",
        "requirement 2 'b': upper: give a limit: lower, upper, or both",
        "requirement 3 'c': always: the window [0, 9] s is not within the horizon [0, 2] s",
        "requirement 4 'd': unit: 'cm' does not fit state 'theta2' (its unit: rad, or deg as it is drawn)",
        "requirement 5 'e': at: 1.234 s is not an output time (the bounds exist on the grid 0:0.05:2 s only)",
        "requirement 6 'f': colour: unknown key (known: name, signal, lower, upper, always, at, eventually, relative, "
        "unit, note, budget)",
        "requirement 6 'f': lower: 2 is greater than upper 1: nothing satisfies it",
    ]
    with pytest.raises(RequirementError, match=r"^requirement 2 'a': name: already used by requirement 1$"):
        parse_requirements([({"name": "a", "signal": "v", "upper": 1.0}, "configuration")] * 2, DESC)
    with pytest.raises(RequirementError, match=r"the system's requirement 1 'x': relative: expected \"reference\""):
        parse_requirements([({"name": "x", "signal": "v", "upper": 1.0, "relative": True}, "system")], DESC)


def test_the_configuration_adds_to_the_systems_requirements_and_a_name_replaces_one():
    shipped = [{"name": "a", "signal": "v", "upper": 1.0}, {"name": "b", "signal": "v", "upper": 2.0}]
    merged = merge_specs(shipped, [{"name": "b", "signal": "v", "upper": 5.0}, {"name": "c", "signal": "F",
                                                                              "upper": 1.0}])
    assert [(s["name"], s["upper"], src) for s, src in merged] == [("a", 1.0, "system"), ("b", 5.0, "configuration"),
                                                                  ("c", 1.0, "configuration")]


def _rtamt(formula: str, signal: np.ndarray) -> float:
    """STL robustness at time 0 of one sampled signal by rtamt (discrete time: the grid index is the time)."""
    rtamt = pytest.importorskip("rtamt")
    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("sig", "float")
    spec.spec = formula
    spec.parse()
    return float(spec.evaluate({"time": list(range(len(signal))), "sig": [float(v) for v in signal]})[0][1])


@pytest.mark.parametrize("spec, formula", [
    ({"upper": 0.5}, "always[0:40] (sig <= 0.5)"),
    ({"lower": -0.2, "upper": 0.8, "always": [0.5, 1.5]}, "always[10:30] ((sig >= -0.2) and (sig <= 0.8))"),
    ({"lower": 0.3, "at": 1.0}, "always[20:20] (sig >= 0.3)"),
    ({"lower": 0.6, "upper": 0.9, "eventually": [1.0, 2.0]}, "eventually[20:40] ((sig >= 0.6) and (sig <= 0.9))"),
])
def test_the_robustness_of_single_trajectories_is_rtamts(spec, formula):
    rng = np.random.default_rng(3)
    V = np.cumsum(rng.normal(0, 0.08, (6, T, 4)), axis=1)
    req = parse_requirement({"name": "r", "signal": "v", **spec}, DESC)
    got = robustness(req, V, np.zeros((T, 4)), t_eval)
    for k in range(len(V)):
        assert got.rho[k] == pytest.approx(_rtamt(formula, V[k, :, 1]), abs=1e-12)


def _loop_robustness(req, V, ref):
    """ρ written out with loops (a second implementation): per trajectory, per time in the window."""
    out = []
    for traj in V:
        margins = []
        for k, tk in enumerate(t_eval):
            if req.window[0] - 1e-9 <= tk <= req.window[1] + 1e-9:
                s = traj[k, req.index] - (ref[k, req.index] if req.relative else 0.0)
                m = math.inf
                if req.upper is not None:
                    m = min(m, req.upper - s)
                if req.lower is not None:
                    m = min(m, s - req.lower)
                margins.append(m)
        out.append((max(margins) if req.operator == "eventually" else min(margins)) * req.scale)
    return np.array(out)


def test_relative_requirements_in_display_units_against_a_second_implementation():
    rng = np.random.default_rng(4)
    V = rng.normal(0, 0.02, (8, T, 4)) + np.linspace(0, 0.1, T)[None, :, None]
    ref = np.tile(np.linspace(0, 0.1, T)[:, None], (1, 4))
    for spec in ({"upper": 1.0, "relative": "reference", "unit": "deg"},
                 {"lower": -2.0, "upper": 2.0, "relative": "reference", "unit": "deg", "eventually": [1.0, 2.0]},
                 {"upper": 3.0, "unit": "deg", "at": 1.5}):
        req = parse_requirement({"name": "r", "signal": "theta2", **spec}, DESC)
        np.testing.assert_allclose(robustness(req, V, ref, t_eval).rho, _loop_robustness(req, V, ref), rtol=1e-13)
    V[2, 7, 0] = np.nan  # a failed trajectory has no robustness
    assert np.isnan(robustness(req, V, ref, t_eval).rho[2])


@pytest.mark.parametrize("operator", ["always", "at", "eventually"])
def test_the_bounds_margin_is_a_guarantee_for_every_trajectory_inside_the_bounds(operator):
    """ρ̲ of the bounds ≤ ρ of any trajectory inside them; for always and at, a trajectory along the binding
    bound attains it."""
    rng = np.random.default_rng(5)
    centre = np.sin(np.linspace(0, 3, T))[:, None] * np.ones((1, 4))
    lower, upper = centre - 0.3, centre + 0.2
    window = {"always": {"always": [0.5, 1.5]}, "at": {"at": 1.0}, "eventually": {"eventually": [0.5, 2.0]}}[operator]
    req = parse_requirement({"name": "r", "signal": "v", "lower": -0.1, "upper": 0.95, **window}, DESC)
    margin, k, side = bounds_margin(req, lower, upper, np.zeros((T, 4)), t_eval)
    inside = lower[None] + rng.uniform(0, 1, (200, T, 4)) * (upper - lower)[None]
    rho = robustness(req, inside, np.zeros((T, 4)), t_eval).rho
    assert np.all(rho >= margin - 1e-15)
    if operator != "eventually":
        along = (upper if side > 0 else lower)[None]
        assert robustness(req, along, np.zeros((T, 4)), t_eval).rho[0] == pytest.approx(margin, abs=1e-15)
        assert t_eval[k] == pytest.approx(1.0 if operator == "at" else t_eval[req.times(t_eval)][
            np.argmin(np.minimum(0.95 - upper[req.times(t_eval), 1], lower[req.times(t_eval), 1] + 0.1))])


def test_verdicts():
    assert verdict(0.2, 0.3, 1e-6, "confirmed")[0] == "holds"
    assert verdict(0.2, 0.3, 1e-6, "unchecked") == (
        "holds", "the final bounds satisfy it with margin 0.2 (bounds not checked against the known trajectories: the "
                 "refinement did not run)")
    assert verdict(0.2, 0.3, 1e-6, "contradicted") == (
        "undecided", "the final bounds satisfy it (margin 0.2), but known trajectories leave the bounds elsewhere: they "
                     "are not confirmed")
    assert verdict(-0.1, 0.3, 1e-6)[0] == "undecided"
    assert verdict(-0.1, -0.05, 1e-6, "contradicted") == ("violated", "a simulated trajectory violates it by 0.05")
    assert verdict(-0.1, -1e-7, 1e-6)[0] == "undecided"  # within the integration error: no verdict
    assert verdict(-0.1, float("nan"), 1e-6)[0] == "undecided"
    with pytest.raises(ValueError, match="bounds: expected one of confirmed, unchecked, contradicted"):
        verdict(0.1, 0.2, 0.0, "sure")


def _peak(c=np.array([0.3, 0.6])):
    """v(p) = 1 − 4|p − c|² at every time on [0, 1]², its exact gradient: a maximum inside the box."""
    def evaluate(P):
        g = 1 - 4 * np.sum((P - c) ** 2, axis=1)
        V = np.repeat(g[:, None, None], T, axis=1) * np.ones((1, 1, 4))
        S = np.repeat((-8 * (P - c))[:, None, None, :], T, axis=1) * np.ones((1, 1, 4, 1))
        return V, S
    return evaluate


def test_the_search_finds_a_violation_only_an_interior_point_has():
    """x ≤ 0.999 is violated only within 0.016 of c = (0.3, 0.6): no corner violates it; from a corner the
    gradient climbs to it within the budget; a limit above the maximum is never reported violated."""
    req = parse_requirement({"name": "r", "signal": "v", "upper": 0.999, "budget": 50}, DESC)
    lo, hi = np.zeros(2), np.ones(2)
    evaluate = _peak()
    corners = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=float)
    assert np.all(robustness(req, evaluate(corners)[0], np.zeros((T, 4)), t_eval).rho > 0.3)
    found = search_counterexample(req, evaluate, corners[:1], lo, hi, np.zeros((T, 4)), t_eval, budget=50)
    assert found.found and found.rho < 0 and found.n_simulations <= 50
    assert np.linalg.norm(found.p - [0.3, 0.6]) < 0.016 and len(found.P) == found.n_simulations
    assert robustness(req, evaluate(found.p[None])[0], np.zeros((T, 4)), t_eval).rho[0] == pytest.approx(found.rho)
    holds = parse_requirement({"name": "r", "signal": "v", "upper": 1.0 + 1e-9}, DESC)
    missed = search_counterexample(holds, evaluate, corners, lo, hi, np.zeros((T, 4)), t_eval, budget=50)
    assert not missed.found and missed.rho >= 0 and missed.n_simulations <= 50


def test_the_gradient_of_the_robustness_is_the_sensitivity_of_the_binding_limit():
    req = parse_requirement({"name": "r", "signal": "theta2", "lower": -1.0, "upper": 1.0, "unit": "deg"}, DESC)
    S = np.zeros((T, 4, 3))
    S[5, 0] = [1.0, -2.0, 0.5]
    np.testing.assert_allclose(gradient(req, S, 5, +1), -DEG * S[5, 0])
    np.testing.assert_allclose(gradient(req, S, 5, -1), DEG * S[5, 0])
    assert tolerance(req, 2.0, 1e-6, 1e-9) == pytest.approx((1e-9 + 2e-6) * DEG)
