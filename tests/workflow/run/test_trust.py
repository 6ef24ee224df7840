"""The shipped pipeline with its trust phases on (corners, convergence in N, the refinement loop and
the holdout bound), on the STS model at a 1 s horizon, through the command line as a user runs it."""

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sts_core.refinement import holdout_bound

from ..conftest import sts_reach

TRUST = """
[motion]
tf = 1.0

[sampling]
samples = 60
chunk_size = 10
validation_samples = 64
simulation_chunk_size = 512

[falsification]
starts = 2
max_calls = 4
max_iterations = 3
"""
SYSTEMS = (("x", "state"), ("y", "output"), ("u", "input"))


def _open(store: Path, group: str) -> xr.Dataset:
    return xr.open_zarr(store, group=group, consolidated=False).load()


def _values(ds: xr.Dataset) -> np.ndarray:
    return np.concatenate([ds[s].transpose("sample", "time", d).values for s, d in SYSTEMS], axis=2)


def _bounds(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    lo = np.concatenate([ds[f"{s}_lower"].transpose("time", d).values for s, d in SYSTEMS], axis=1)
    up = np.concatenate([ds[f"{s}_upper"].transpose("time", d).values for s, d in SYSTEMS], axis=1)
    return lo, up


def _leaving(V: np.ndarray, lo: np.ndarray, up: np.ndarray, rtol=1e-6, atol=1e-9) -> np.ndarray:
    """Samples with a point outside [lo − tol, up + tol] (plain NumPy, apart from the pipeline's check)."""
    tol = atol + rtol * np.maximum(np.abs(lo), np.abs(up))
    return np.flatnonzero(np.any((V < lo - tol) | (V > up + tol), axis=(1, 2)))


@pytest.fixture(scope="module")
def trusted(tmp_path_factory):
    d = tmp_path_factory.mktemp("trust")
    (d / "trust.toml").write_text(TRUST)
    proc = sts_reach("run", "--config", str(d / "trust.toml"), "--store", str(d / "a.zarr"), "--workers", "2",
                     "--out", str(d / "report"))
    return d, proc


def test_every_known_trajectory_ends_inside_the_final_bounds(trusted):
    d, proc = trusted
    store = d / "a.zarr"
    final, sampled = _bounds(_open(store, "falsified")), _bounds(_open(store, "bounds"))
    corners, validation = _open(store, "corners"), _open(store, "validation")
    assert corners.sizes["sample"] == 4096 and np.all(corners["status"].values == 0)
    assert len(_leaving(_values(corners), *sampled)) > 0  # the sampled bounds alone do not hold
    assert len(_leaving(_values(corners), *final)) == 0
    assert len(_leaving(_values(validation), *final)) == 0
    from workflow.config import RunConfig

    samples = _open(store, "samples")
    d = RunConfig.from_file(d_cfg := store.parent / "trust.toml").description
    assert d_cfg.exists()
    V_b = d.values(samples["x"].transpose("sample", "time", "state").values, samples["p"].values)
    assert len(_leaving(V_b, *final)) == 0  # x, y and u of P_b
    record = json.loads(xr.open_zarr(store, group="falsified", consolidated=False).attrs["record"])
    assert record["converged"] and record["rounds"]
    first = record["rounds"][0]
    assert first["found"]["corners"]["n_witnesses"] == len(_leaving(_values(corners), *sampled))
    worst = first["found"]["corners"]["worst"][0]
    assert {"sample", "t", "component", "side", "excess", "excess_relative", "p"} <= set(worst)
    assert first["n_widened"] > 0 and first["n_segment_points"] > 0 and first["n_search_points"] > 0
    assert sum(first["n_widened_per_component"].values()) == first["n_widened"]
    assert list(first["n_widened_per_component"])[:2] == ["theta1", "theta2"]
    corners_of_round = np.array(first["vertex_corners"])
    assert len(corners_of_round) == first["n_vertices"] and np.all((0 <= corners_of_round) & (corners_of_round < 4096))
    evidence = _open(store, "falsified")["p_evidence"].values
    assert evidence.shape == (record["n_evidence"], 12) and len(evidence) > 0
    assert "bounds confirmed" in proc.stderr


def test_the_summary_opens_with_the_verdict_and_the_holdout_bound(trusted):
    d, _ = trusted
    md = (d / "report" / "summary.md").read_text().splitlines()
    body = [line for line in md[1:] if line.strip()]
    assert body[0].startswith("**Bounds confirmed against every known trajectory**")
    summary = json.loads((d / "report" / "summary.json").read_text())
    h = summary["trust"]["holdout"]
    assert h["M"] == 64 and h["beta"] == 1e-6
    for key in ("x", "y", "u", "any"):
        assert h[key]["epsilon"] == pytest.approx(holdout_bound(h[key]["k"], 64, 1e-6), rel=1e-12)
    assert body[1].startswith("**Probability of leaving**") and f"ε = {h['any']['epsilon']:.4g}" in body[1]
    assert h["any"]["k"] == 0 and h["any"]["epsilon"] == pytest.approx(1 - 1e-6 ** (1 / 64))
    assert summary["trust"]["confirmed"] is True
    assert summary["claims_from"] == "falsified"
    assert "convergence.png" in summary["figures"] and (d / "report" / "convergence.png").stat().st_size > 10_000
    assert "## Convergence in the number of samples" in "\n".join(md)


def test_the_runs_report_drawn_on_its_cluster_equals_sts_reach_report_in_one_process(trusted, tmp_path):
    """`sts-reach run` writes its report on its cluster (figures drawn and the corners' containment computed
    as tasks, the workers warmed up first); `sts-reach report` alone does everything in its process: the
    same figures, byte for byte, and the same summary but for the report's own time."""
    d, _ = trusted
    sts_reach("report", "--store", str(d / "a.zarr"), "--out", str(tmp_path / "alone"))
    a, b = (json.loads((r / "summary.json").read_text()) for r in (d / "report", tmp_path / "alone"))
    assert a["corners_in_bounds"]["x"]["n_samples"] == 4096 and "x" in a["corners_in_falsified"]
    a.pop("report_seconds"), b.pop("report_seconds")
    assert a == b
    for png in sorted((d / "report").glob("*.png")):
        assert png.read_bytes() == (tmp_path / "alone" / png.name).read_bytes(), png.name


def test_validation_set_is_iid_and_the_sample_set_a_hypercube(trusted):
    """A Latin hypercube puts exactly one of its M points in each of M equal strata of every parameter;
    i.i.d. uniform points almost never do (the holdout bound needs them i.i.d.)."""
    d, _ = trusted
    ref = _open(d / "a.zarr", "reference")
    lo, up = ref["p_lower"].values, ref["p_upper"].values

    def is_hypercube(P):
        U = (P - lo) / (up - lo)
        strata = np.floor(U * len(P)).astype(int)
        return all(sorted(strata[:, j]) == list(range(len(P))) for j in range(P.shape[1]))

    assert is_hypercube(_open(d / "a.zarr", "samples")["p"].values)
    P_s = _open(d / "a.zarr", "validation")["p"].values
    assert not is_hypercube(P_s) and np.all((P_s >= lo) & (P_s <= up))


def test_convergence_in_N_matches_an_independent_count(trusted):
    d, _ = trusted
    store = d / "a.zarr"
    conv, bounds = _open(store, "convergence"), _open(store, "bounds")
    assert conv["n_samples"].values.tolist() == [50, 60]
    for s, _ in SYSTEMS:
        np.testing.assert_array_equal(conv[f"{s}_lower"].values[-1], bounds[f"{s}_lower"].values)
        np.testing.assert_array_equal(conv[f"{s}_upper"].values[-1], bounds[f"{s}_upper"].values)
    V = _values(_open(store, "corners"))
    for k in range(2):
        lo = np.concatenate([conv[f"{s}_lower"].values[k] for s, _ in SYSTEMS], axis=1)
        up = np.concatenate([conv[f"{s}_upper"].values[k] for s, _ in SYSTEMS], axis=1)
        assert conv["corners_leaving_any"].values[k] == len(_leaving(V, lo, up))


def test_a_run_killed_before_the_refinement_resumes_to_identical_results(trusted, tmp_path):
    """The run dies just before writing the ``falsified`` group (a seeded, certain fault); the rerun
    computes only the refinement, and every group equals the uninterrupted Dask run's, bit for bit."""
    d, _ = trusted
    store = tmp_path / "b.zarr"
    args = ("run", "--config", str(d / "trust.toml"), "--store", str(store), "--serial", "--no-report")
    died = sts_reach(*args, env={"STS_REACH_DIE_AT": "group:falsified:before"}, check=False)
    assert died.returncode == 99, died.stderr[-2000:]
    assert (store / "bounds").is_dir() and (store / "convergence").is_dir() and not (store / "falsified").exists()
    again = sts_reach(*args)
    assert "integrations: 0 of" in again.stderr and "refinement round 1" in again.stderr
    phases = set(json.loads(again.stdout[again.stdout.index("{"):])["timings_s"])
    assert {"refinement", "sensitivity analysis"} <= phases  # what was missing, and what depends on it
    assert not phases & {"over-approximation", "convergence in N"}  # what was stored is not recomputed
    for group in ("bounds", "convergence", "falsified"):
        a, b = _open(d / "a.zarr", group), _open(store, group)
        assert set(a.variables) == set(b.variables)
        for name in a.variables:
            assert a[name].dtype == b[name].dtype and a[name].values.tobytes() == b[name].values.tobytes(), name
    ra, rb = (json.loads(_open(s, "falsified").attrs["record"]) for s in (d / "a.zarr", store))
    untimed = lambda r: {k: v for k, v in r.items() if k not in ("time", "time_per_time_step")}  # noqa: E731
    assert [untimed(r) for r in ra.pop("rounds")] == [untimed(r) for r in rb.pop("rounds")]
    assert untimed(ra) == untimed(rb)


BUDGET = """
[motion]
tf = 1.0

[sampling]
samples = 20
chunk_size = 10
validation_samples = 16
simulation_chunk_size = 512

[falsification]
max_rounds = 0

[trust]
convergence = false
"""


def test_an_exhausted_budget_is_said_first_and_in_the_exit_status(tmp_path):
    """A budget of 0 rounds: the loop checks, finds corners outside the sampled bounds (20 samples leave
    many) and stops, so the bounds cannot be confirmed; the run says so first, with what still leaves,
    in its exit status, and no claim is printed as holding."""
    cfg = tmp_path / "budget.toml"
    cfg.write_text(BUDGET)
    proc = sts_reach("run", "--config", str(cfg), "--store", str(tmp_path / "c.zarr"), "--serial",
                     "--out", str(tmp_path / "report"), check=False)
    assert proc.returncode == 4, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    left = summary["trust"]["remaining"]["corners"]
    V = _values(_open(tmp_path / "c.zarr", "corners"))
    assert left == len(_leaving(V, *_bounds(_open(tmp_path / "c.zarr", "falsified")))) > 0
    assert (f"sts-reach: bounds NOT confirmed: the refinement budget ran out after 0 round(s) with known "
            f"trajectories outside the bounds (corners {left})") in proc.stderr
    md = [line for line in (tmp_path / "report" / "summary.md").read_text().splitlines()[1:] if line.strip()]
    assert md[0].startswith("**Bounds NOT confirmed: the refinement budget ran out** (0 of 0 rounds) with known "
                            f"trajectories still outside the final over-approximation (corners {left})")
    assert summary["trust"]["confirmed"] is False and summary["trust"]["rounds"] == 0
    assert all(c["holds"] in (False, "not confirmed") for c in summary["claims"])
    assert any(c["holds"] == "not confirmed" for c in summary["claims"])
    assert "| yes |" not in "\n".join(md)


SOUND = """
[motion]
tf = 0.2

[sampling]
samples = 8
chunk_size = 8
validation_samples = 8
corners = false

[falsification]
enabled = false

[trust]
convergence = false
guaranteed = true
"""


def test_the_sound_bound_runs_beside_the_sampled_one(tmp_path):
    """The option's phase on the paper's box: the sound bound is computed and reported, and it is not
    finite past t0 there (the interval mass matrix over the box cannot be inverted)."""
    cfg = tmp_path / "sound.toml"
    cfg.write_text(SOUND)
    proc = sts_reach("run", "--config", str(cfg), "--store", str(tmp_path / "g.zarr"), "--serial",
                     "--out", str(tmp_path / "report"))
    g = _open(tmp_path / "g.zarr", "guaranteed")
    assert g.attrs["finite_until"] == 0.0 and "guaranteed bounds: finite until t = 0 s" in proc.stderr
    assert np.all(g["S_x_lower"].values[0] == 0) and np.all(np.isinf(g["S_x_upper"].values[1:]))
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["guaranteed"]["finite_until_s"] == 0.0
    assert all(v is None for v in summary["guaranteed"]["width_ratio_at"].values())
    assert "## A sound bound of the sensitivities, side by side" in (tmp_path / "report" / "summary.md").read_text()


LEAKY = {"motion": {"tf": 1.0},
         "sampling": {"samples": 2, "chunk_size": 2, "validation_samples": 200, "simulation_chunk_size": 100,
                      "corners": False},
         "falsification": {"starts": 1, "max_calls": 1, "max_iterations": 1, "max_rounds": 3},
         "trust": {"convergence": False}}


def _clopper_pearson(k: int, M: int, beta: float) -> float:
    """ε with P(Bin(M, ε) ≤ k) = β, by a root-find on SciPy's binomial CDF (apart from holdout_bound's
    beta quantile)."""
    from scipy.optimize import brentq
    from scipy.stats import binom

    return 1.0 if k == M else brentq(lambda e: binom.cdf(k, M, e) - beta, 1e-15, 1 - 1e-15, xtol=1e-15, rtol=1e-13)


@pytest.fixture(scope="module")
def leaky(tmp_path_factory):
    """The STS model from 2 samples of P_b (bounds that 200 i.i.d. trajectories leave) with one validation
    sample failed as a collapsing step would: the holdout set leaves, feeds the loop, and the record's k
    and ε can be checked against a count made here."""
    import workflow.run.tasks as tasks
    from sts_core import Status, uniform_samples
    from workflow.config import RunConfig
    from workflow.run.executors import SerialExecutor
    from workflow.run.pipeline import run_analysis

    folder = tmp_path_factory.mktemp("leaky")
    config = RunConfig.from_dict(LEAKY)
    s = config["sampling"]
    bad = uniform_samples(config.box, s["validation_samples"], s["validation_seed"])[17]
    real = tasks.simulate

    def failing(cfg, p, sensitivities, t_eval=None):
        sol = real(cfg, p, sensitivities, t_eval)
        hit = np.flatnonzero(np.all(p == bad, axis=1))
        if not sensitivities and len(hit) and t_eval is None:
            sol.status[hit] = Status.STEP_SIZE_COLLAPSE
            sol.x[hit, 50:] = np.nan
        return sol

    mp = pytest.MonkeyPatch()
    mp.setattr(tasks, "simulate", failing)
    try:
        run_analysis(config, folder / "s.zarr", SerialExecutor(), log=lambda m: None)
    finally:
        mp.undo()
    return config, folder / "s.zarr"


def test_the_holdout_bound_counts_every_trajectory_that_leaves_and_every_failed_one(leaky):
    """k and ε of the record against plain NumPy: the validation trajectories outside the bounds the holdout
    set judged (the held-out variables), within the containment tolerance, plus the failed one, for x, y, u
    and any; ε = Bin⁻¹(k, M, β) by a root-find on the binomial CDF."""
    config, store = leaky
    final = _open(store, "falsified")
    record = json.loads(final.attrs["record"])
    assert record["holdout_fed"]  # the holdout set left and fed the loop
    validation = _open(store, "validation")
    ok = validation["status"].values == 0
    assert (~ok).sum() == 1  # the failed sample is in the store
    V = _values(validation)[ok]
    h = record["holdout"]
    beta = config["trust"]["beta"]
    assert h["M"] == 200 and h["failed"] == 1 and h["beta"] == beta
    lo = {s: final[f"{s}_held_out_lower"].transpose("time", d).values for s, d in SYSTEMS}
    up = {s: final[f"{s}_held_out_upper"].transpose("time", d).values for s, d in SYSTEMS}
    start = 0
    leaving_any = np.zeros(len(V), dtype=bool)
    for s, d in SYSTEMS:
        n = lo[s].shape[1]
        tol = 1e-9 + 1e-6 * np.maximum(np.abs(lo[s]), np.abs(up[s]))
        part = V[:, :, start:start + n]
        out = np.any((part < lo[s] - tol) | (part > up[s] + tol), axis=(1, 2))
        leaving_any |= out
        assert h[s]["k"] == int(out.sum()) + 1, s  # + the failed sample, which is not known to stay inside
        assert h[s]["epsilon"] == pytest.approx(_clopper_pearson(h[s]["k"], 200, beta), rel=1e-9)
        start += n
    assert h["any"]["k"] == int(leaving_any.sum()) + 1 > 10
    assert h["any"]["epsilon"] == pytest.approx(_clopper_pearson(h["any"]["k"], 200, beta), rel=1e-9)


def test_when_the_holdout_set_feeds_the_loop_the_final_bounds_contain_the_judged_ones(leaky):
    """The final bounds are the hull of the held-out bounds and the refined ones: they contain the bounds
    the holdout set judged (so the probability of leaving them is ≤ ε too), and every validation
    trajectory that fed the loop."""
    _, store = leaky
    final = _open(store, "falsified")
    lo, up = _bounds(final)
    held_lo = np.concatenate([final[f"{s}_held_out_lower"].transpose("time", d).values for s, d in SYSTEMS], axis=1)
    held_up = np.concatenate([final[f"{s}_held_out_upper"].transpose("time", d).values for s, d in SYSTEMS], axis=1)
    assert np.all(lo <= held_lo) and np.all(up >= held_up)
    assert np.any(lo < held_lo) or np.any(up > held_up)  # the refinement after the holdout widened something
    validation = _open(store, "validation")
    V = _values(validation)[validation["status"].values == 0]
    assert len(_leaving(V, held_lo, held_up)) > 10 and len(_leaving(V, lo, up)) == 0


def test_every_point_the_refinement_added_lies_inside_the_final_bounds(leaky):
    """The refinement's points (p_evidence: witness segments and search points) simulated again here: none
    leaves the final over-approximation (the loop re-checks them every round)."""
    from workflow.run.tasks import simulate

    config, store = leaky
    final = _open(store, "falsified")
    P = final["p_evidence"].values
    sol = simulate(config, P, sensitivities=False)
    assert len(P) > 50 and np.all(sol.status == 0)
    assert len(_leaving(config.description.values(sol.x, P), *_bounds(final))) == 0


def _hull_width(store: Path, d) -> np.ndarray:
    """Width (T, n_v) of the hull of every trajectory the run simulated: the corners, P_s and P_b."""
    samples = _open(store, "samples")
    V = [d.values(samples["x"].transpose("sample", "time", "state").values, samples["p"].values)]
    for group in ("corners", "validation"):
        ds = _open(store, group)
        V.append(_values(ds)[ds["status"].values == 0])
    V = np.concatenate(V)
    return V.max(axis=0) - V.min(axis=0)


def test_the_final_bounds_are_at_most_a_little_wider_than_every_known_trajectory(trusted):
    """An upper limit on the width (a refinement that widened too much would pass every containment test):
    the final over-approximation is at most 25 % wider than the hull of the 4,096 corners, P_b and P_s,
    median over time per component (measured 1.00–1.10), and never narrower than it."""
    from workflow.config import RunConfig

    d_dir, _ = trusted
    store = d_dir / "a.zarr"
    d = RunConfig.from_file(d_dir / "trust.toml").description
    hull = _hull_width(store, d)[1:]
    lo, up = _bounds(_open(store, "falsified"))
    ratio = (up - lo)[1:] / np.where(hull > 0, hull, np.nan)
    median = np.nanmedian(ratio, axis=0)
    assert np.all(median >= 1.0 - 1e-6) and np.all(median <= 1.25), median


def test_the_widened_bounds_are_those_of_the_evidence_and_the_evidence_lies_inside(trusted):
    """The refinement's points (p_evidence), simulated again here in one batch: the final sensitivity
    bounds are the sampled ones widened by exactly these points' sensitivities (to 1e-4 of the width:
    measured 2e-5, the integrator's step sizes follow the batch), and every one of their trajectories
    lies inside the final over-approximation."""
    from workflow.config import RunConfig
    from workflow.run.tasks import simulate

    d_dir, _ = trusted
    store = d_dir / "a.zarr"
    config = RunConfig.from_file(d_dir / "trust.toml")
    d = config.description
    final, sampled = _open(store, "falsified"), _open(store, "bounds")
    P = final["p_evidence"].values
    assert len(P) > 100
    sol = simulate(config, P, sensitivities=True)
    assert np.all(sol.status == 0)
    S = d.stacked_sensitivities(sol.x, sol.S_x, P)

    def stacked(ds, side):
        return np.concatenate([ds[f"S_{s}_{side}"].transpose("time", dim, "param").values for s, dim in SYSTEMS], axis=1)

    lower, upper = stacked(final, "lower"), stacked(final, "upper")
    width = upper - lower
    scale = np.where(width > 0, width, np.inf)
    assert np.max(np.abs(lower - np.minimum(stacked(sampled, "lower"), S.min(axis=0))) / scale) < 1e-4
    assert np.max(np.abs(upper - np.maximum(stacked(sampled, "upper"), S.max(axis=0))) / scale) < 1e-4
    assert len(_leaving(d.values(sol.x, P), *_bounds(final))) == 0


def test_on_a_toy_that_must_widen_the_final_bounds_stay_near_its_exact_reachable_set(tmp_path):
    """The pendulum from 3 samples: the sampled bounds miss much of the reachable set, so the refinement must
    widen them; the final bounds contain the hull of an exhaustive 9³ grid and are at most 25 % wider than it
    (median over time per component), and contain the trajectories of the refinement's own points, which
    left the bounds of a round here."""
    from sts_core.grid import grid_hull
    from workflow.config import RunConfig
    from workflow.run.executors import SerialExecutor
    from workflow.run.pipeline import run_analysis

    config = RunConfig.from_dict({"problem": {"system": "pendulum"},
                                  "sampling": {"samples": 3, "chunk_size": 3, "validation_samples": 30,
                                               "simulation_chunk_size": 30},
                                  "falsification": {"starts": 2, "max_calls": 1, "max_iterations": 1}})
    run_analysis(config, tmp_path / "p.zarr", SerialExecutor(), log=lambda m: None)
    lo, up = grid_hull(config.description, 9)
    final = _bounds(_open(tmp_path / "p.zarr", "falsified"))
    record = json.loads(_open(tmp_path / "p.zarr", "falsified").attrs["record"])
    assert record["converged"] and record["n_widened_entries"] > 1000
    # a round found points of its own evidence outside its bounds: the loop's re-check of them matters here
    assert any(r["found"].get("evidence", {}).get("n_witnesses", 0) for r in record["rounds"])
    tol = 1e-9 + 1e-6 * np.maximum(np.abs(final[0]), np.abs(final[1]))
    assert np.all(final[0] <= lo + tol) and np.all(final[1] >= up - tol)
    sampled = _bounds(_open(tmp_path / "p.zarr", "bounds"))
    assert len(_leaving(_values(_open(tmp_path / "p.zarr", "corners")), *sampled)) > 0  # the sampled ones miss
    ratio = np.nanmedian(((final[1] - final[0]) / np.where(up - lo > 0, up - lo, np.nan))[1:], axis=0)
    assert np.all(ratio <= 1.25), ratio
    from workflow.run.tasks import simulate

    P = _open(tmp_path / "p.zarr", "falsified")["p_evidence"].values  # the refinement's own points, simulated again
    sol = simulate(config, P, sensitivities=False)
    assert len(P) > 20 and len(_leaving(config.description.values(sol.x, P), *final)) == 0
