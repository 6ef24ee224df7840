"""Requirements answered by a run (``[[requirement]]``, a model file's ``requirements``, the STS system's own):
exact verdicts and margins on a system whose reachable set is known, a violation only an interior point has
found by the gradient search, every counterexample simulated again by SciPy's ``solve_ivp``, a change of the
requirements recomputing nothing but their group, and each mistake refused in one line before any work."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from workflow.api import analyse
from workflow.config import register_plugin

from ..conftest import sts_reach
from ..conformance import AFFINE, C, D, E, K, NOMINAL, AffineClosedLoop, affine_exact_hull

SMALL = {"sampling": {"samples": 24, "chunk_size": 8, "validation_samples": 32, "simulation_chunk_size": 16},
         "falsification": {"starts": 2, "max_calls": 3, "max_iterations": 2}}


def _affine_values(P: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[x, y, u] (k, T, 6) of the affine closed loop by solve_ivp (rtol 1e-12), apart from the pipeline's integrator."""
    sys = AffineClosedLoop()
    out = []
    for p in P:
        sol = solve_ivp(lambda _t, x: sys.A @ x + sys.B @ p, (t[0], t[-1]), sys.x0, t_eval=t, rtol=1e-12, atol=1e-14)
        x = sol.y.T
        out.append(np.concatenate([x, x @ C.T + D @ p, -x @ K.T + E @ p], axis=1))
    return np.array(out)


def test_the_affine_systems_verdicts_and_margins_are_exact(tmp_path):
    """Its reachable set's hull is attained at box corners, which the run simulates: each margin from the bounds and
    from the trajectories equals the exact worst robustness over the box, so each verdict is the true one."""
    register_plugin(AFFINE)
    t = np.linspace(0.0, 2.0, 41)
    lo, up = affine_exact_hull(t)
    ref = _affine_values(NOMINAL[None], t)[0]
    k1 = 20  # t = 1 s
    dev = np.maximum(up[:, 1] - ref[:, 1], ref[:, 1] - lo[:, 1]).max()
    band = (lo[-1, 5] - 0.01, up[-1, 5] + 0.01)
    exact = {  # name → (spec, the exact worst robustness over the box)
        "x1 below, holds": ({"signal": "x1", "upper": up[:, 0].max() + 0.05}, 0.05),
        "x1 below, violated": ({"signal": "x1", "upper": up[:, 0].max() - 0.05}, -0.05),
        "y2 above at 1 s": ({"signal": "y2", "lower": lo[k1, 3] + 0.1, "at": 1.0}, -0.1),
        "x2 near its reference": ({"signal": "x2", "relative": "reference", "lower": -dev - 0.02, "upper": dev + 0.02},
                                  0.02),
    }
    eventually = {"signal": "u1", "lower": band[0], "upper": band[1], "eventually": [1.0, 2.0]}
    cfg = {**SMALL, "problem": {"system": AFFINE.name},
           "requirement": [{"name": n, **spec} for n, (spec, _) in exact.items()] + [{"name": "u1 in a band", **eventually}]}
    tree = analyse(cfg, tmp_path / "a.zarr", serial=True)
    req = tree["requirements"].ds
    scale = np.abs(up - lo).max()
    for name, (_, margin) in exact.items():
        one = req.sel(requirement=name)
        assert float(one.margin_lower) == pytest.approx(margin, abs=1e-6 * scale), name
        assert float(one.margin_upper) == pytest.approx(margin, abs=1e-6 * scale), name
        assert str(one.verdict.values) == ("violated" if margin < 0 else "holds"), name
    lo_u, up_u = lo[20:, 5], up[20:, 5]
    one = req.sel(requirement="u1 in a band")
    assert float(one.margin_lower) == pytest.approx(np.max(np.minimum(band[1] - up_u, lo_u - band[0])), abs=1e-6 * scale)
    assert str(one.verdict.values) == "holds" and float(one.margin_upper) >= float(one.margin_lower)
    # every counterexample a corner of the box, violating again when simulated by solve_ivp
    for name in ("x1 below, violated", "y2 above at 1 s"):
        one = req.sel(requirement=name)
        p = one.counterexample_p.values
        assert np.all((p == AFFINE.build({}).box.lower) | (p == AFFINE.build({}).box.upper)), p
        V = _affine_values(p[None], t)[0]
        spec = exact[name][0]
        k = int(np.argmin(np.abs(t - float(one.time))))
        value = V[k, 0] if spec["signal"] == "x1" else V[k, 3]
        assert value > spec["upper"] if "upper" in spec else value < spec["lower"]
        np.testing.assert_allclose(one.counterexample_x.values, V[:, :2], rtol=1e-6, atol=1e-8)
    assert np.all(np.isnan(req.sel(requirement="x1 below, holds").counterexample_p.values))
    assert int(req.simulations.sum()) == 0  # every verdict from the bounds and the known trajectories


PEAK = '''"""A first-order lag towards g(p) = 1 - 4|p - c|^2, which peaks inside the box, at c = (0.3, 0.6)."""
states = {"x": "1"}
parameters = {"a": (0.5, 0.0, 1.0, "1"), "b": (0.5, 0.0, 1.0, "1")}
inputs = {"u": "1"}
outputs = {"g": "1"}
x0 = {"x": 0.0}
time = (0.0, 2.0, 0.05)
requirements = [{"name": "x stays below 0.98", "signal": "x", "upper": 0.98}]


def control(t, x, p, m):
    return {"u": 1 - 4 * ((p.a - 0.3) ** 2 + (p.b - 0.6) ** 2)}


def dynamics(t, x, u, p, m):
    return {"x": 2.0 * (u.u - x.x)}


def output(t, x, u, p, m):
    return {"g": u.u}
'''
X_MAX = 1 - np.exp(-4.0)  # x(tf) at c, the largest x over the box and the horizon: 0.98168


def _peak_x(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    g = 1 - 4 * np.sum((p - [0.3, 0.6]) ** 2)
    return solve_ivp(lambda _t, x: 2.0 * (g - x), (t[0], t[-1]), [0.0], t_eval=t, rtol=1e-12, atol=1e-14).y[0]


@pytest.fixture(scope="module")
def peak(tmp_path_factory):
    folder = tmp_path_factory.mktemp("peak")
    (folder / "peak.py").write_text(PEAK)
    cfg = {"problem": {"model": str(folder / "peak.py")}, "sampling": {"samples": 40, "validation_samples": 40},
           "requirement": [{"name": "x stays below 0.983", "signal": "x", "upper": 0.983}]}
    return folder, cfg, analyse(cfg, folder / "p.zarr", serial=True)


def test_a_violation_only_an_interior_point_has_is_found_by_the_gradient_search(peak):
    """x ≤ 0.98 fails only within 0.03 of c: no sample, validation trajectory, corner or vertex violates it,
    and the search, from the Proposition-1 vertex, finds a counterexample within its 50 simulations."""
    _, _, tree = peak
    t = tree["reference"].ds.time.values
    known = [tree[g].ds.x.sel(state="x").values for g in ("samples", "validation", "corners")]
    assert max(float(v.max()) for v in known) < 0.98  # none of the trajectories the run has violates it
    one = tree["requirements"].ds.sel(requirement="x stays below 0.98")
    assert str(one.verdict.values) == "violated" and str(one.nearest_source.values) == "search"
    assert 0 < int(one.simulations) <= 50 and float(one.margin_upper) < 0
    p = one.counterexample_p.values
    x = _peak_x(p, t)
    assert x.max() > 0.98 and x.max() - 0.98 == pytest.approx(-float(one.margin_upper), rel=1e-6)
    np.testing.assert_allclose(one.counterexample_x.values[:, 0], x, rtol=1e-7, atol=1e-9)


def test_a_requirement_that_holds_is_never_violated_and_the_bounds_keep_the_search_inside(peak):
    """x ≤ 0.983 holds (the largest x is 0.98168): the bounds cross the limit, the search comes near it but
    finds no violation: undecided, never violated; and no trajectory the searches simulated leaves the bounds."""
    _, _, tree = peak
    one = tree["requirements"].ds.sel(requirement="x stays below 0.983")
    assert str(one.verdict.values) == "undecided" and float(one.margin_lower) < 0
    assert 0 <= float(one.margin_upper) <= 0.983 - X_MAX + 1e-3  # the search came within 0.1 % of the maximum
    assert np.all(np.isnan(one.counterexample_p.values))
    assert json.loads(tree["requirements"].attrs["contradicted"]) == []


def test_changing_the_requirements_recomputes_their_group_only(peak, tmp_path):
    """The requirements are questions asked of the results: another set recomputes the requirements group and
    nothing else (the same store, every other group bit for bit); none removes it."""
    folder, cfg, tree = peak
    store = tmp_path / "p.zarr"
    import shutil

    shutil.copytree(folder / "p.zarr", store)
    before = {g: {k: v.values.tobytes() for k, v in tree[g].ds.variables.items()} for g in ("bounds", "falsified")}
    logs = []
    again = analyse({**cfg, "requirement": [{"name": "x below 10 after 0.5 s", "signal": "x", "upper": 10.0,
                                             "always": [0.5, 2.0]}]}, store, serial=True, log=logs.append)
    assert any("other requirements than the store answers" in m for m in logs)
    assert not any(m.startswith("integrations: ") and "0 of" not in m for m in logs)
    assert list(again["requirements"].ds.requirement.values) == ["x stays below 0.98", "x below 10 after 0.5 s"]
    assert str(again["requirements"].ds.verdict.sel(requirement="x below 10 after 0.5 s").values) == "holds"
    for g, variables in before.items():
        assert {k: v.values.tobytes() for k, v in again[g].ds.variables.items()} == variables, g
    source = (folder / "peak.py").read_text().replace('requirements = [{"name": "x stays below 0.98", "signal": "x", '
                                                      '"upper": 0.98}]', "")
    (tmp_path / "peak.py").write_text(source)  # the same equations, declarations and name: the same store
    bare = analyse({**cfg, "problem": {"model": str(tmp_path / "peak.py")}, "requirement": []}, store, serial=True)
    assert "requirements" not in bare.children


def test_the_paper_run_answers_the_papers_statements(default_run):
    """θ2 ≤ 0 and θ3 ≥ 0 hold; θ1(tf) within 0.5° of vertical is violated by a box corner, which solve_ivp on the
    model's NumPy closed forms confirms; the run exits 6 and says so; the report opens with the table."""
    from sts_core.systems.sts.closed_loop import STSClosedLoop  # noqa: F401
    from workflow.accuracy import solve_ivp_trajectories
    from workflow.config import RunConfig

    store, report, proc = default_run
    assert proc.returncode == 6
    assert "'theta1 upright at tf' violated by" in proc.stderr.splitlines()[-1]
    req = xr.open_zarr(store, group="requirements", consolidated=False).load()
    verdicts = dict(zip(req.requirement.values, req.verdict.values))
    assert verdicts == {"theta2 never positive": "holds", "theta3 never negative": "holds",
                        "theta1 upright at tf": "violated", "theta1 within 0.5 deg of the reference at tf": "holds"}
    one = req.sel(requirement="theta1 upright at tf")
    config = RunConfig.from_dict(None)
    x, _ = solve_ivp_trajectories(config.problem.closed_loop, one.counterexample_p.values[None], config.problem.t_eval,
                                  False, 1e-12, 1e-12)
    theta1_tf = np.rad2deg(x[0, -1, 0])
    assert theta1_tf > 90.5 and theta1_tf - 90.5 == pytest.approx(-float(one.margin_upper), rel=1e-5)
    assert float(one.epsilon) > 0 and int(one.k_validation) >= 1  # P_s has trajectories beyond 0.5° too
    md = (report / "summary.md").read_text()
    first = md.index("## Requirements")
    assert first < md.index("| claim | paper |") and "**theta1 upright at tf**" in md
    assert (report / "requirements.png").stat().st_size > 10_000


def test_a_mistake_in_a_requirement_is_one_line_each_before_any_work(tmp_path):
    (tmp_path / "bad.toml").write_text('''
[[requirement]]
name = "torso never leans back"
signal = "theta22"
upper = 0.0

[[requirement]]
name = "settles"
signal = "theta1"
at = 9.0
unit = "cm"
''')
    start = time.perf_counter()
    proc = sts_reach("run", "--config", str(tmp_path / "bad.toml"), "--store", str(tmp_path / "s.zarr"), check=False)
    seconds = time.perf_counter() - start
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        "sts-reach: configuration error: requirement 1 'torso never leans back': signal: 'theta22' is not a state, "
        "output or input of the system (states: theta1, theta2, theta3, dtheta1, dtheta2, dtheta3; outputs: xCoM, "
        "yCoM, dxCoM, dyCoM; inputs: tau_h, tau_s, F_x, F_y)",
        "sts-reach: configuration error: requirement 2 'settles': unit: 'cm' does not fit state 'theta1' (its unit: "
        "rad, or deg as it is drawn)",
        "sts-reach: configuration error: requirement 2 'settles': upper: give a limit: lower, upper, or both",
        "sts-reach: configuration error: requirement 2 'settles': at: 9 s lies outside the horizon [0, 3.5] s"]
    assert not Path(tmp_path / "s.zarr").exists() and seconds < 10  # no cluster started, no store made


def test_a_model_files_claims_are_refused_pointing_at_requirements(tmp_path):
    (tmp_path / "m.py").write_text(PEAK.replace("requirements = ", "claims = "))
    proc = sts_reach("run", "--model", str(tmp_path / "m.py"), "--store", str(tmp_path / "s.zarr"), check=False)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"sts-reach: configuration error: problem.model: {tmp_path / 'm.py'}: claims: not a declaration of a model "
        'file; its requirements are `requirements = [{"name": ..., "signal": ..., "upper": ...}, ...]`']
