"""The ``sensitivity`` group of a run (which parameter matters, and when), checked against paths
independent of the pipeline's: SALib's DGSM fed the stored derivatives, a Monte Carlo estimate of the
Sobol indices from new simulations (scipy.stats.sobol_indices), a resumed run, and a reduction that
never reads a sensitivity back."""

import json
import shutil

import numpy as np
import pytest
import xarray as xr

from workflow import sensitivity
from workflow.config import RunConfig
from workflow.run.executors import SerialExecutor
from workflow.run.pipeline import run_analysis

from ...conftest import shared_once
from ..conftest import sts_reach

SYSTEMS = (("x", "state"), ("y", "output"), ("u", "input"))


def _stored(store):
    samples = xr.open_zarr(store, group="samples", consolidated=False)
    ok = samples["status"].values == 0
    return samples["x"].values[ok], samples["S_x"].values[ok], samples["p"].values[ok]


def test_salib_dgsm_fed_the_stored_derivatives_gives_the_stored_measures(default_run):
    """SALib.analyze.dgsm estimates ν_j = E[(∂v/∂p_j)²] from its own finite-difference layout (a base row,
    then p + h e_j for each j). Fed rows whose outputs are v + h S_j (the stored exact derivatives), its
    difference quotients are S_j, so it must return the stored ν, and its DGSM index (population variance
    of the base outputs) the stored bound on the total index, for every component of x, y and u."""
    from SALib.analyze import dgsm as salib_dgsm

    store, _, _ = default_run
    d = RunConfig.from_dict(None).description
    x, S_x, p = _stored(store)
    V, S = d.values(x, p), d.stacked_sensitivities(x, S_x, p)
    gsa = sensitivity(store)
    n, n_p = p.shape
    problem = {"num_vars": n_p, "names": list(d.parameters.names),
               "bounds": np.stack([d.box.lower, d.box.upper], axis=1).tolist()}
    h = 2.0**-20
    X = np.repeat(p, n_p + 1, axis=0)
    X.reshape(n, n_p + 1, n_p)[:, 1:, :] += h * np.eye(n_p)
    checked = 0
    for t_index in (35, 175, 350):
        for sym, dim in SYSTEMS:
            for i, name in enumerate(getattr(d, {"x": "states", "y": "outputs", "u": "inputs"}[sym]).names):
                k = d.slices[sym].start + i
                v, s = V[:, t_index, k], S[:, t_index, k, :]
                v = v - v.mean()  # the same ν and variance; v + h s then rounds less (h s ≪ |v| otherwise)
                Y = np.concatenate([v[:, None], v[:, None] + h * s], axis=1).ravel()
                result = salib_dgsm.analyze(problem, X, Y, num_resamples=2, seed=1)
                here = gsa.isel(time=t_index).sel({dim: name})
                np.testing.assert_allclose(here[f"dgsm_{sym}"].values, result["vi"], rtol=1e-6, atol=1e-12 * s.std() ** 2,
                                           err_msg=f"{sym} {name} t={t_index}")
                np.testing.assert_allclose(here[f"total_upper_{sym}"].values, result["dgsm"], rtol=1e-6,
                                           err_msg=f"{sym} {name} t={t_index}")
                checked += 1
    assert checked == 3 * 14


def test_dgsm_bound_lies_above_a_monte_carlo_estimate_of_the_total_sobol_index(default_run):
    """New simulations, apart from the run: scipy.stats.sobol_indices (Saltelli 2010, 256 × 14 closed-loop
    simulations) estimates the total and first-order indices of θ1, θ2 and yCoM at t_f and of τs at 1.65 s.
    The run's DGSM bound must not lie below the estimate's 99 % confidence interval, nor the run's ρ²
    above the first-order one's (both from P_b's 500 samples; ρ² by the lower end of its own 99 %
    interval, Fisher's z: near 0 it is biased up by about 1/N)."""
    from scipy.stats import sobol_indices, uniform

    from workflow.run.tasks import simulate

    store, _, _ = default_run
    config = RunConfig.from_dict(None)
    d = config.description
    gsa = sensitivity(store)
    picks = [("x", "state", "theta1", -1), ("x", "state", "theta2", -1), ("y", "output", "yCoM", -1),
             ("u", "input", "tau_s", 165)]

    def outputs(P: np.ndarray) -> np.ndarray:  # (n_p, k) → (4, k)
        sol = simulate(config, P.T, sensitivities=False)
        assert np.all(sol.status == 0)
        V = d.values(sol.x, P.T)
        return np.stack([V[:, t, d.slices[sym].start + getattr(d, {"x": "states", "y": "outputs", "u": "inputs"}[sym])
                           .names.index(name)] for sym, _, name, t in picks])

    dists = [uniform(loc=lo, scale=up - lo) for lo, up in zip(d.box.lower, d.box.upper)]
    result = sobol_indices(func=outputs, n=256, dists=dists, rng=np.random.default_rng(2018))
    ci = result.bootstrap(confidence_level=0.99, n_resamples=400)
    for row, (sym, dim, name, t) in enumerate(picks):
        here = gsa.sel({dim: name}).isel(time=t)
        bound, rho2 = here[f"total_upper_{sym}"].values, here[f"first_lower_{sym}"].values
        assert np.all(bound >= ci.total_order.confidence_interval.low[row]), (name, bound, result.total_order[row])
        z = np.arctanh(np.sqrt(rho2)) - 2.576 / np.sqrt(gsa.attrs["n_samples"] - 3)
        rho2_low = np.tanh(np.maximum(z, 0.0)) ** 2
        assert np.all(rho2_low <= ci.first_order.confidence_interval.high[row]), (name, rho2, result.first_order[row])
        top = int(np.argmax(result.total_order[row]))
        assert bound[top] >= 0.5 * result.total_order[row, top]  # the bound is informative where it matters


SHORT = """
[motion]
tf = 0.5

[sampling]
samples = 30
chunk_size = 10
validation_samples = 10
simulation_chunk_size = 10
corners = false

[falsification]
starts = 1
max_calls = 2
"""


def _group_bytes(store, group):
    ds = xr.open_zarr(store, group=group, consolidated=False).load()
    # its attributes but the seconds its stage took (a measurement, not a result)
    return {name: ds[name].values.tobytes() for name in ds.variables}, {k: v for k, v in ds.attrs.items() if k != "timings"}


@pytest.fixture(scope="session")
def short_run(tmp_path_factory):
    """An uninterrupted serial run of SHORT (no report), once per session; the tests that change it copy it."""
    def build(folder):
        (folder / "short.toml").write_text(SHORT)
        sts_reach("run", "--config", str(folder / "short.toml"), "--serial", "--no-report", "--store",
                  str(folder / "whole.zarr"))

    folder, _ = shared_once(tmp_path_factory, "short-run", build)
    return folder / "whole.zarr"


def test_a_run_killed_before_the_sensitivity_group_computes_only_that_group_again(tmp_path, short_run):
    """Killed just before the sensitivity group is written, the next run computes that group and the
    requirements after it (its record names no other phase and no chunk) and it is bit-identical to an uninterrupted run's."""
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    run = ("run", "--config", str(config), "--serial", "--no-report")
    killed = sts_reach(*run, "--store", str(tmp_path / "killed.zarr"), env={"STS_REACH_DIE_AT": "group:sensitivity:before"},
                       check=False)
    assert killed.returncode == 99  # the hook's exit: the kill happened there
    assert (tmp_path / "killed.zarr" / "falsified" / "zarr.json").exists()
    assert not (tmp_path / "killed.zarr" / "sensitivity").exists()
    again = sts_reach(*run, "--store", str(tmp_path / "killed.zarr"))
    record = json.loads(again.stdout[again.stdout.index("{"):])
    # and the requirements, written after it (their margins read the vertices' stored values again)
    assert set(record["timings_s"]) == {"reference", "integrations", "sensitivity analysis", "vertex values",
                                        "requirements"}
    assert not any(record["computed_chunks"].values())
    assert _group_bytes(tmp_path / "killed.zarr", "sensitivity") == _group_bytes(short_run, "sensitivity")


def test_a_recomputed_chunk_makes_every_derived_group_go_first(tmp_path, monkeypatch, short_run):
    """A chunk recomputed (its completion record cleared) and a run killed before the sensitivity group:
    the store is left without that group and without the others it replaced, never with the old ones
    beside the new bounds; the next run rebuilds them."""
    config = tmp_path / "short.toml"
    config.write_text(SHORT)
    run = ("run", "--config", str(config), "--serial", "--no-report", "--store", str(tmp_path / "s.zarr"))
    shutil.copytree(short_run, tmp_path / "s.zarr")  # a finished run of SHORT, changed below
    before = _group_bytes(tmp_path / "s.zarr", "sensitivity")
    import zarr

    from storage.schema import COMPLETION

    zarr.open_array(tmp_path / "s.zarr" / "samples" / COMPLETION / "chunk_complete", mode="r+")[1] = 0
    killed = sts_reach(*run, env={"STS_REACH_DIE_AT": "group:falsified:before"}, check=False)
    assert killed.returncode == 99
    present = {g for g in ("bounds", "convergence", "falsified", "sensitivity") if (tmp_path / "s.zarr" / g).exists()}
    assert present == {"bounds", "convergence"}
    again = sts_reach(*run)
    assert "refinement" in json.loads(again.stdout[again.stdout.index("{"):])["timings_s"]
    assert _group_bytes(tmp_path / "s.zarr", "sensitivity") == before


def test_the_reduction_reads_the_chunks_sums_a_window_at_a_time_and_no_sensitivity(tmp_path, monkeypatch):
    """On a store of 20 chunks with a window of 3: no read of x or S_x, no read of more than 3 chunks' sums
    or samples at once, and the same bits as the default window (the sums are added in chunk order)."""
    from storage.store import Store
    from workflow.run import importance

    config = RunConfig.from_dict({"motion": {"tf": 0.2}, "sampling": {"samples": 40, "chunk_size": 2,
                                                                     "validation_samples": 0, "corners": False},
                                  "falsification": {"enabled": False}, "trust": {"convergence": False}})
    run_analysis(config, tmp_path / "s.zarr", SerialExecutor(), log=lambda m: None)
    store = Store.open_or_create(tmp_path / "s.zarr", config.data, config.hash, "")
    whole = importance.stored_moments(config, store)

    reads = []
    real = Store.read_region

    def recording(self, group, name, region):
        out = real(self, group, name, region)
        reads.append((group, name, len(out)))
        return out

    monkeypatch.setattr(Store, "read_region", recording)
    monkeypatch.setattr(importance, "BOUNDS_WINDOW", 3)
    windowed = importance.stored_moments(config, store)
    assert reads and not [r for r in reads if r[1] in ("x", "S_x")]
    assert max(n for g, name, n in reads if "chunk" in name) == 3
    assert max(n for g, name, n in reads if name in ("p", "status")) == 3 * 2
    for sym in ("x", "y", "u"):
        for field in ("d_min", "d_max", "d_sum", "d_sumsq", "dq_sum", "S_sumsq", "gram", "q_sum", "q_sumsq"):
            assert getattr(windowed[sym], field).tobytes() == getattr(whole[sym], field).tobytes(), (sym, field)
        assert windowed[sym].n == whole[sym].n == 40


def test_the_default_runs_report_names_the_parameters_behind_each_claim(default_run):
    """summary.json's sensitivity section against the stored group read by hand: each claim on the bounds
    names the three parameters of the largest width shares where the claim is decided, with their
    shares and bounds; the figures are PNGs; summary.md has the section."""
    store, report, _ = default_run
    summary = json.loads((report / "summary.json").read_text())
    section = summary["sensitivity"]
    gsa = sensitivity(store)
    required = [{"symbol": r["symbol"], "component": r["signal"].split(".")[-1], "t": r["time"]}
                for r in summary["requirements"] if r.get("symbol")]  # decided where the margin is least
    on_bounds = required + [r for r in summary["claims"] if r.get("symbol")]
    # the requirements θ2, θ3, θ1 (two readings), then the claims yCoM, ẏCoM, τs, Fx, Fy
    assert len(section["claims"]) == len(on_bounds) == 9
    names = list(gsa["param"].values)
    for row, claim in zip(section["claims"], on_bounds):
        dim = dict(SYSTEMS)[claim["symbol"]]
        k = int(np.argmin(np.abs(gsa["time"].values - claim["t"])))
        share = gsa[f"width_share_{claim['symbol']}"].sel({dim: claim["component"]}).values[k]
        top = np.argsort(-share)[:3]
        assert [q["param"] for q in row["parameters"]] == [names[j] for j in top]
        np.testing.assert_allclose([q["width_share"] for q in row["parameters"]], share[top], rtol=1e-12)
    theta2 = next(r for r in on_bounds if r["component"] == "theta2")  # decided where r̄_θ2 is largest
    bounds = xr.open_zarr(store, group="falsified", consolidated=False)
    assert theta2["t"] == float(bounds["time"].values[int(np.argmax(bounds["x_upper"].sel(state="theta2").values))])
    for name in ("sensitivity.png", "active_subspace.png"):
        assert name in summary["figures"] and (report / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (report / "summary.md").read_text()
    assert "## Which parameter matters, and when" in md and "{m3, lc1, lc2, lc3}" in md


def test_the_readme_states_the_default_runs_numbers(default_run):
    """The sensitivity paragraph of docs/results.md, number by number, from the default run's group."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[3] / "docs" / "results.md").read_text(encoding="utf-8")
    store, _, _ = default_run
    gsa = sensitivity(store)
    tf = gsa.isel(time=-1)
    t1 = tf.sel(state="theta1")
    total = t1["total_upper_x"].to_series().nlargest(3)
    assert list(total.index) == ["lc2", "l2", "m3"]
    assert f"S^T ≤ {total['lc2']:.3f} for lc2, {total['l2']:.3f} for l2 and {total['m3']:.3f} for m3" in readme
    rho = t1["first_lower_x"].to_series()
    assert f"(ρ² ≥ {rho['lc2']:.3f}, {rho['l2']:.3f}, {rho['m3']:.3f})" in readme
    share = t1["width_share_x"].to_series().nlargest(3)
    assert list(share.index) == ["m3", "lc2", "l2"]
    assert (f"m3 {100 * share['m3']:.1f} %, lc2 {100 * share['lc2']:.1f} %, l2\n{100 * share['l2']:.1f} %" in readme
            or f"m3 {100 * share['m3']:.1f} %, lc2 {100 * share['lc2']:.1f} %, l2 {100 * share['l2']:.1f} %" in readme)
    m3 = tf.sel(param="m3")
    assert (f"S^T ≤ {m3['total_upper_x'].sel(state='theta2').item():.2f} and "
            f"{m3['total_upper_x'].sel(state='theta3').item():.3f} at t_f") in readme
    spike = gsa.sel(time=0.18, output="dyCoM", param="m3")["width_share_y"].item()
    assert f"ẏCoM spike at 0.18 s ({100 * spike:.1f} % of its width)" in readme
    values = gsa["eigenvalues_x"].values
    assert f"{100 * values[0] / values.sum():.1f} % of the\nspectrum of x" in readme
    sets = json.loads(gsa.attrs["collinear_sets"])["x"]
    assert sets[0]["params"] == ["m3", "lc1", "lc2", "lc3"]
    assert f"(collinearity {sets[0]['collinearity']:.1f})" in readme
