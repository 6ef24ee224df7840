"""The paper's method for a model file, as a user runs it: the three-link arm (a mass matrix solved by m.solve,
an uncertain initial angle, the LQR designed by the tool) run, compared over its design variables and tuned,
its bounds against solve_ivp trajectories of the same equations written in the test; a pool and a search of a
model file without STS designs or metrics; bad pools and searches refused in one line each, before any
cluster starts."""

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from sts_core.systems import BUILTIN_MODELS

from .conftest import sts_reach

THREE_LINK = Path(BUILTIN_MODELS["three_link"])
SMALL_RUN = 'sampling = { samples = 30, validation_samples = 30, chunk_size = 15, simulation_chunk_size = 32 }\n'
L, G = (0.4, 0.35, 0.25), 9.81


def _chain(phi: np.ndarray, w: np.ndarray, masses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M(φ), the velocity terms c and gravity g of the chain with point masses at the links' ends."""
    mu = np.array([[sum(masses[max(i, j):]) for j in range(3)] for i in range(3)])
    Lij = np.outer(L, L)
    M = mu * Lij * np.cos(phi[:, None] - phi[None, :])
    c = (mu * Lij * np.sin(phi[:, None] - phi[None, :])) @ w**2
    g = np.array([sum(masses[i:]) * G * L[i] * np.cos(phi[i]) for i in range(3)])
    return M, c, g


def _nominal_input(tau: float) -> np.ndarray:
    """û(t): the plan's torques by inverse dynamics at the nominal masses (2, 1.5, 1 + 0.5 kg), a cubic blend
    from (−60°, 30°, 80°) to (60°, 90°, 100°) in 2 s, then held."""
    start, end = np.radians([-60.0, 30.0, 80.0]), np.radians([60.0, 90.0, 100.0])
    s = min(max(tau / 2.0, 0.0), 1.0)
    b, db, ddb = 3 * s**2 - 2 * s**3, (6 * s - 6 * s**2) / 2.0, (6 - 12 * s) / 4.0 if tau < 2.0 else 0.0
    M, c, g = _chain(start + (end - start) * b, (end - start) * db, (2.0, 1.5, 1.5))
    Q = M @ ((end - start) * ddb) + c + g
    return np.array([Q.sum(), Q[1] + Q[2], Q[2]])


def _three_link_by_hand(P: np.ndarray, ref: xr.Dataset, store: Path) -> np.ndarray:
    """x (k, T, 6) of the arm by SciPy's solve_ivp (rtol 1e-10): the chain's M, c, g written here with
    np.linalg.solve, under u = û − K(t)(x − x̂) with û the plan's inverse dynamics written here and the tool's
    tabulated x̂ and K, interpolated by SciPy's CubicHermiteSpline from their values and slopes (the controller
    as the run applies it), x(0) = (φ10, 30°, 80°, 0, 0, 0)."""
    from scipy.interpolate import CubicHermiteSpline

    from storage.store import store_attrs
    from workflow.config import RunConfig

    config = RunConfig.from_dict(json.loads(store_attrs(store)["config"]))
    signals = {s.name: s for s in config.description.system.equations.declarations.computed}
    x_hat, K = (CubicHermiteSpline(signals[n].t, signals[n].values, signals[n].slopes, axis=0)
                for n in ("x_hat", "K_lqr"))
    t = ref.time.values
    out = []
    for p in P:
        masses = (p[0], p[1], p[2] + p[3])

        def rhs(tau, x):
            u = _nominal_input(tau) - K(tau) @ (x - x_hat(tau))
            M, c, g = _chain(x[:3], x[3:], masses)
            Q = np.array([u[0] - u[1], u[1] - u[2], u[2]])
            return np.concatenate([x[3:], np.linalg.solve(M, Q - c - g)])

        x0 = [p[4], np.radians(30), np.radians(80), 0.0, 0.0, 0.0]
        sol = solve_ivp(rhs, (t[0], t[-1]), x0, t_eval=t, method="DOP853", rtol=1e-10, atol=1e-12)
        out.append(sol.y.T)
    return np.array(out)


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    """`sts-reach run` of the shipped three_link.toml at 30 + 30 samples (the corners, the refinement, the
    requirements)."""
    folder = tmp_path_factory.mktemp("three-link")
    shipped = (THREE_LINK.parent / "three_link.toml").read_text()  # its [integration] tolerances among them
    (folder / "run.toml").write_text(shipped.replace('model = "three_link.py"', f'model = "{THREE_LINK}"')
                                     + '\n[sampling]\nsamples = 30\nvalidation_samples = 30\nchunk_size = 15\n')
    proc = sts_reach("run", "--config", str(folder / "run.toml"), "--store", str(folder / "a.zarr"), "--workers", "2",
                     "--out", str(folder / "report"))
    return folder, proc


def test_the_three_link_arms_bounds_contain_solve_ivp_trajectories_of_the_same_equations(arm):
    """8 of the 32 corners and 4 interior points of the box, simulated by solve_ivp on the equations written in the
    test: inside the final bounds (to the containment tolerance); S(t0) = ∂x0/∂p (1 for φ1 and its start φ10)."""
    folder, _ = arm
    store = folder / "a.zarr"
    ref = xr.open_zarr(store, group="reference", consolidated=False).load()
    final = xr.open_zarr(store, group="falsified", consolidated=False).load()
    box = np.stack([ref.p_lower.values, ref.p_upper.values])
    rng = np.random.default_rng(4)
    corners = xr.open_zarr(store, group="corners", consolidated=False)["p"].values
    corners = corners[rng.choice(len(corners), 8, replace=False)]  # 5.5 s each by solve_ivp in Python
    interior = box[0] + rng.uniform(0, 1, (4, 5)) * (box[1] - box[0])
    X = _three_link_by_hand(np.concatenate([corners, interior]), ref, store)
    lo, up = final.x_lower.values, final.x_upper.values
    tol = 1e-9 + 1e-6 * np.maximum(np.abs(lo), np.abs(up))
    assert np.all((X >= lo - tol) & (X <= up + tol))
    samples = xr.open_zarr(store, group="samples", consolidated=False)
    S0 = samples.S_x.isel(time=0).values  # (sample, state, param)
    expected = np.zeros(S0.shape[1:])
    expected[0, 4] = 1.0
    np.testing.assert_array_equal(S0, np.broadcast_to(expected, S0.shape))


def test_the_three_link_arms_requirements_and_report_name_its_own_components(arm):
    folder, proc = arm
    req = xr.open_zarr(folder / "a.zarr", group="requirements", consolidated=False).load()
    assert set(req.requirement.values) == {"tip reaches 0.75 m", "shoulder within 1 deg of the plan at tf"}
    md = (folder / "report" / "summary.md").read_text()
    assert "phi1" in md and "theta1" not in md and "STS" not in md and "paper" not in md.lower()


POOL = '''
[run]
problem = {{ model = "{model}" }}
{run}
[[design]]
name = "nominal"

[[design]]
name = "light input penalty"
R_scale = 0.2

[[design]]
name = "stiff terminal"
S_scale = [5.0, 5.0, 5.0, 1.0, 1.0, 1.0]
'''


def test_a_model_files_pool_compares_its_own_design_variables_and_metrics(tmp_path):
    """[[design]] by value (R_scale, S_scale of the tool's LQR), no STS design or metric: the default metrics are
    the model's requirements' shortfalls; each design's gain is its own (designed from its weights)."""
    (tmp_path / "pool.toml").write_text(POOL.format(model=THREE_LINK, run=SMALL_RUN))
    proc = sts_reach("compare", "--pool", str(tmp_path / "pool.toml"), "--store", str(tmp_path / "c.zarr"),
                     "--workers", "2", "--out", str(tmp_path / "rep"))
    out = json.loads(proc.stdout)
    assert [d["status"] for d in out["designs"].values()] == ["analysed"] * 3
    rk = xr.open_zarr(tmp_path / "c.zarr", group="ranking", consolidated=False).load()
    assert list(rk.metric.values) == ["shortfall of tip reaches 0.75 m",
                                      "shortfall of shoulder within 1 deg of the plan at tf"]
    gains = []
    for key in out["designs"].values():
        from storage.store import store_attrs
        from workflow.config import RunConfig

        config = RunConfig.from_dict(json.loads(store_attrs(tmp_path / "c.zarr" / "designs" / key["key"])["config"]))
        gains.append(next(s.values for s in config.description.system.equations.declarations.computed
                          if s.name == "K_lqr"))
    assert not np.allclose(gains[0], gains[1]) and not np.allclose(gains[0], gains[2])
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "TCST" not in md and "theta1" not in md


SEARCH = '''
[run]
problem = {{ model = "{model}" }}
{run}
[space]
R_scale = [0.1, 3.0]

[budget]
designs = 4

[fidelity]
screen = 15
rungs = []
finalists = 1
'''


def test_a_model_file_is_tuned_over_its_lqr_weights_and_the_best_design_is_confirmed(tmp_path):
    """A search over R_scale (one log-uniform factor per input): the screen, then the best design confirmed by the
    whole analysis beside the nominal design, which is the baseline."""
    (tmp_path / "search.toml").write_text(SEARCH.format(model=THREE_LINK, run=SMALL_RUN))
    proc = sts_reach("tune", "--search", str(tmp_path / "search.toml"), "--store", str(tmp_path / "t.zarr"),
                     "--workers", "2", "--out", str(tmp_path / "rep"))
    assert proc.returncode == 0, proc.stderr
    screen = xr.open_zarr(tmp_path / "t.zarr", group="screen", consolidated=False).load()
    assert list(screen.variable.values) == ["R_scale[0]", "R_scale[1]", "R_scale[2]"]
    assert list(screen.design.values[:1]) == ["nominal"] and np.all(screen.design_value.values[0] == 1.0)
    values = screen.design_value.values[1:]
    assert np.all((values >= 0.1) & (values <= 3.0))
    rk = xr.open_zarr(tmp_path / "t.zarr", group="ranking", consolidated=False).load()
    assert set(rk.controller.values) == {"nominal", str(screen.design.values[screen.finalist.values == 1][0])}
    assert np.all(rk.confirmed.values == 1)
    assert "measured against the baseline design 'nominal'" in (tmp_path / "rep" / "summary.md").read_text()


@pytest.mark.parametrize("command, text, lines", [
    ("compare", POOL + '\n[[design]]\nname = "bad"\nR_scale = 50.0\nKP = 3.0\n', [
        "sts-reach compare: pool error: {pool}: design 4 ('bad'): key 'KP': unknown (a design of this model gives its "
        "design variables: Q_scale, R_scale, S_scale; or its own model file: model)",
        "sts-reach compare: pool error: {pool}: design 4 ('bad'): key R_scale: 50 lies outside its range [0.1, 10]"]),
    ("tune", SEARCH.replace("R_scale = [0.1, 3.0]", "KP = [5.0, 80.0]\nKD = [1.0, 16.0]"), [
        "sts-reach tune: search error: {pool}: space.KP: unknown (the system's design variables: Q_scale, R_scale, "
        "S_scale)",
        "sts-reach tune: search error: {pool}: space.KD: unknown (the system's design variables: Q_scale, R_scale, "
        "S_scale)"]),
])
def test_a_bad_pool_or_search_is_refused_one_line_a_mistake_before_any_cluster(tmp_path, command, text, lines):
    path = tmp_path / "in.toml"
    path.write_text(text.format(model=THREE_LINK, run=SMALL_RUN))
    proc = sts_reach(command, "--pool" if command == "compare" else "--search", str(path), "--store",
                     str(tmp_path / "s.zarr"), check=False)
    assert proc.returncode == 2 and proc.stderr.splitlines() == [line.format(pool=path) for line in lines]
    assert not (tmp_path / "s.zarr").exists() and "dask:" not in proc.stderr
