"""``sts-reach compare``: a pool of designs as one batch into one store, ranked by the worst case.

A pool of 3 designs on a 0.5 s horizon with 12 + 12 samples (the default trust phases on: the
convergence study, the refinement and the holdout bound), run once per module; the other tests copy
its store and add to it."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from workflow.design.compare import run_comparison
from workflow.run.executors import SerialExecutor
from workflow.design.pool import PoolError, load_pool

from ..conftest import sts_reach

THETA1_METRIC = """[[metric]]
name = "theta1 at tf"
variable = "x"
components = ["theta1"]
at = "tf"
group = "tracking"

"""
RUN = """
[run]
motion = { tf = 0.5 }
sampling = { samples = 12, validation_samples = 12, corners = false, chunk_size = 6, simulation_chunk_size = 6 }
falsification = { starts = 2, max_calls = 4 }

[[metric]]
name = "CoM at tf"
variable = "y"
components = ["xCoM", "yCoM"]
at = "tf"
reduce = "norm"
group = "tracking"

""" + THETA1_METRIC + """[[metric]]
name = "shoulder torque"
variable = "u"
components = ["tau_s"]
weight = 2.0
group = "loads"
"""

DESIGNS = """
[[design]]
name = "paper"

[[design]]
name = "Q x10"
Q_scale = 10.0

[[design]]
name = "authors TCST"
gain = "authors-tcst"
"""

FOURTH = """
[[design]]
name = "shoulders R x10"
R_scale = [1.0, 10.0, 10.0, 10.0]
"""


def write_pool(folder: Path, *parts: str, name: str = "pool.toml") -> Path:
    path = folder / name
    path.write_text(RUN + "".join(parts))
    return path


def tree_digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (the lock file aside)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".sts-reach.lock"}


def group_arrays(path: Path, group: str) -> dict[str, np.ndarray]:
    ds = xr.open_zarr(path, group=group, consolidated=False)
    return {k: ds[k].values for k in ds.variables}


def assert_groups_equal(a: Path, b: Path, groups: tuple[str, ...], label: str = "") -> None:
    """Each of ``groups`` of store ``a`` array for array equal to ``b``'s (``label`` names the store in messages)."""
    for group in groups:
        A, B = group_arrays(a, group), group_arrays(b, group)
        assert A.keys() == B.keys(), f"{label}{group}"
        for k in A:
            np.testing.assert_array_equal(A[k], B[k], err_msg=f"{label}{group}/{k}")


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare")
    pool = load_pool(write_pool(folder, DESIGNS))
    store = folder / "three.zarr"
    record = run_comparison(pool, store, SerialExecutor(), log=lambda m: None)
    return folder, pool, store, record


def test_every_design_is_analysed_into_one_store_with_a_controller_dimension(compared):
    folder, pool, store, record = compared
    assert [d["status"] for d in record.designs.values()] == ["analysed"] * 3
    tree = xr.open_datatree(store, engine="zarr", consolidated=False)
    assert {"bounds", "hull", "ranking", "designs"} <= set(tree.children)
    assert list(tree["bounds"]["controller"].values) == ["paper", "Q x10", "authors TCST"]
    for d in pool.designs:  # the comparison's bounds are each design's own final (refined) bounds
        own = xr.open_zarr(store / "designs" / d.key, group="falsified", consolidated=False)
        np.testing.assert_array_equal(tree["bounds"].y_upper.sel(controller=d.name, output="yCoM").values,
                                      own.y_upper.sel(output="yCoM").values)
        assert json.loads(own.attrs["record"])["converged"]
    # the Monte Carlo hull lies inside the over-approximation (every sampled trajectory is known)
    hull, bounds = tree["hull"].ds, tree["bounds"].ds
    for sym in ("x", "y", "u"):
        tol = 1e-9 + 1e-6 * np.abs(bounds[f"{sym}_upper"].values)
        assert np.all(hull[f"{sym}_upper"].values <= bounds[f"{sym}_upper"].values + tol)
        assert np.all(hull[f"{sym}_lower"].values >= bounds[f"{sym}_lower"].values - tol)


def test_ranking_matches_metrics_computed_by_hand_from_the_stored_bounds(compared):
    folder, pool, store, record = compared
    rk = xr.open_zarr(store, group="ranking", consolidated=False).load()
    by_hand = []
    for d in pool.designs:
        f = xr.open_zarr(store / "designs" / d.key, group="falsified", consolidated=False).load()
        ref = xr.open_zarr(store / "designs" / d.key, group="reference", consolidated=False).load()
        last = {"time": -1}

        def dev(sym, comp, at_tf):
            hat = ref[f"{sym}_hat"].sel({f.x_lower.dims[1] if sym == "x" else f[f"{sym}_lower"].dims[1]: comp})
            lo = f[f"{sym}_lower"].sel({f[f"{sym}_lower"].dims[1]: comp})
            up = f[f"{sym}_upper"].sel({f[f"{sym}_upper"].dims[1]: comp})
            e = np.maximum(abs(up - hat), abs(lo - hat))
            return e.isel(last) if at_tf else e.max("time")

        com = float(np.hypot(dev("y", "xCoM", True), dev("y", "yCoM", True)))
        by_hand.append([com, float(dev("x", "theta1", True)), float(dev("u", "tau_s", False))])
    by_hand = np.array(by_hand)
    np.testing.assert_allclose(rk.oa_metric.values, by_hand, rtol=1e-12)
    normalised = by_hand / by_hand[0]  # the baseline is the first design ("paper")
    score = (normalised @ np.array([1.0, 1.0, 2.0])) / 4.0
    np.testing.assert_allclose(rk.score.values, score, rtol=1e-12)
    assert list(rk["rank"].values) == list(np.argsort(np.argsort(score)) + 1)
    assert rk.score.sel(controller="paper").item() == pytest.approx(1.0)
    tracking = normalised[:, :2].mean(axis=1)
    np.testing.assert_allclose(rk.group_score.sel(metric_group="tracking").values, tracking, rtol=1e-12)
    rho = json.loads(rk.attrs["spearman"])
    assert -1 <= rho["rho"] <= 1 and rho["n"] == 3


def test_the_monte_carlo_ranking_matches_one_computed_by_hand_from_the_designs_trajectories(compared):
    """The hull group is every design's min and max over its own stored P_b and P_s trajectories; mc_metric,
    its normalisation, mc_score and mc_rank follow from that hull with the metrics' definitions (NumPy
    here), Spearman's ρ between score and mc_score is SciPy's on them, and the Pareto front is the set of
    designs that no other design dominates in the two groups' scores (a brute-force check)."""
    from scipy.stats import spearmanr

    from workflow.config import RunConfig

    folder, pool, store, record = compared
    rk = xr.open_zarr(store, group="ranking", consolidated=False).load()
    hull = xr.open_zarr(store, group="hull", consolidated=False).load()
    mc = []
    for d in pool.designs:
        root = store / "designs" / d.key
        desc = RunConfig.from_dict(json.loads(xr.open_zarr(root, consolidated=False).attrs["config"])).description
        samples = xr.open_zarr(root, group="samples", consolidated=False).load()
        validation = xr.open_zarr(root, group="validation", consolidated=False).load()
        V = np.concatenate([desc.values(samples.x.transpose("sample", "time", "state").values, samples.p.values),
                            np.concatenate([validation[s].transpose("sample", "time", dim).values
                                            for s, dim in (("x", "state"), ("y", "output"), ("u", "input"))], axis=2)])
        lo, up = V.min(axis=0), V.max(axis=0)
        for s, dim in (("x", "state"), ("y", "output"), ("u", "input")):
            sl = desc.slices[s]
            np.testing.assert_array_equal(hull[f"{s}_lower"].sel(controller=d.name).transpose("time", dim).values, lo[:, sl])
            np.testing.assert_array_equal(hull[f"{s}_upper"].sel(controller=d.name).transpose("time", dim).values, up[:, sl])
        ref = xr.open_zarr(root, group="reference", consolidated=False).load()

        def dev(sym, dim, comp):
            hat = ref[f"{sym}_hat"].sel({dim: comp}).values
            k = list(desc.components[sym].names).index(comp)
            sl = desc.slices[sym]
            return np.maximum(np.abs(up[:, sl][:, k] - hat), np.abs(lo[:, sl][:, k] - hat))

        mc.append([np.hypot(dev("y", "output", "xCoM")[-1], dev("y", "output", "yCoM")[-1]),
                   dev("x", "state", "theta1")[-1], dev("u", "input", "tau_s").max()])
    mc = np.array(mc)
    np.testing.assert_allclose(rk.mc_metric.values, mc, rtol=1e-12)
    mc_n = mc / mc[0]
    np.testing.assert_allclose(rk.mc_normalised.values, mc_n, rtol=1e-12)
    mc_score = mc_n @ np.array([1.0, 1.0, 2.0]) / 4.0
    np.testing.assert_allclose(rk.mc_score.values, mc_score, rtol=1e-12)
    assert list(rk.mc_rank.values) == list(np.argsort(np.argsort(mc_score)) + 1)
    rho = json.loads(rk.attrs["spearman"])
    assert rho["rho"] == pytest.approx(spearmanr(rk.score.values, mc_score).statistic, abs=1e-12)
    g = rk.group_score.transpose("controller", "metric_group").values
    front = [not any(np.all(g[j] <= g[i]) and np.any(g[j] < g[i]) for j in range(len(g)) if j != i)
             for i in range(len(g))]
    assert list(rk.pareto.values.astype(bool)) == front


def test_spearman_compares_the_two_rankings_it_names(compared):
    """The rank correlation between the over-approximation's scores and the Monte Carlo ones, on the store's
    bounds with the designs' hulls permuted (so that the two rankings disagree): SciPy's ρ of the two
    score vectors, not of one with itself."""
    from scipy.stats import spearmanr

    from workflow.design.compare import rank_designs

    folder, pool, store, _ = compared
    b = xr.open_zarr(store, group="bounds", consolidated=False).load()
    h = xr.open_zarr(store, group="hull", consolidated=False).load()
    names = [str(n) for n in b.controller.values]
    bounds = {k: b[k].transpose("controller", "time", ...).values for k in b.data_vars if k[0] in "xyu" and "_" in k}
    order = [2, 0, 1]
    hull = {k: h[k].transpose("controller", "time", ...).values[order] for k in h.data_vars}
    out = rank_designs(pool, names, bounds, hull, {})
    expected = spearmanr(out["score"], out["mc_score"]).statistic
    assert abs(expected - 1.0) > 0.1  # the permuted hulls rank the designs otherwise
    assert out["spearman"]["rho"] == pytest.approx(expected, abs=1e-12) and out["spearman"]["n"] == 3


def test_adding_a_design_computes_only_it_and_leaves_the_others_bit_identical(compared, tmp_path):
    folder, pool, store, _ = compared
    copy = tmp_path / "four.zarr"
    shutil.copytree(store, copy)
    before = {d.key: tree_digest(copy / "designs" / d.key) for d in pool.designs}
    four = load_pool(write_pool(tmp_path, DESIGNS, FOURTH))
    record = run_comparison(four, copy, SerialExecutor(), log=lambda m: None)
    for d in pool.designs:
        assert sum(record.designs[d.name]["computed_chunks"].values()) == 0
        assert tree_digest(copy / "designs" / d.key) == before[d.key]
    assert sum(record.designs["shoulders R x10"]["computed_chunks"].values()) == 4  # 2 + 2 chunks of 6
    rk = xr.open_zarr(copy, group="ranking", consolidated=False)
    old = xr.open_zarr(store, group="ranking", consolidated=False)
    np.testing.assert_array_equal(rk.oa_metric.sel(controller=list(pool.names)).values, old.oa_metric.values)


def test_a_killed_comparison_resumes_to_bit_identical_results(compared, tmp_path):
    folder, pool, store, _ = compared
    pool_file = write_pool(tmp_path, DESIGNS)
    killed = tmp_path / "killed.zarr"
    args = ("compare", "--pool", str(pool_file), "--store", str(killed), "--serial", "--no-report")
    proc = sts_reach(*args, env={"STS_REACH_DIE_AT": "chunk:validation:1:data"}, check=False)
    assert proc.returncode == 99  # it died mid-way: after the data of a chunk, before its completion record
    assert not (killed / "ranking").exists()
    sts_reach(*args)
    for d in pool.designs:
        assert_groups_equal(store / "designs" / d.key, killed / "designs" / d.key,
                            ("samples", "validation", "bounds", "convergence", "falsified"), f"{d.name}/")
    assert_groups_equal(store, killed, ("bounds", "hull", "ranking"))


def test_broken_designs_are_reported_failed_and_the_others_complete(compared, tmp_path):
    folder, pool, store, _ = compared
    copy = tmp_path / "broken.zarr"
    shutil.copytree(store, copy)
    broken = """
[[design]]
name = "riccati fails"
S = [1e200, 1e200, 1e200, 1e200, 1e200, 1e200]

[[design]]
name = "unreachable pose"
final_com = [0.0, 3.0]
"""
    pool_file = write_pool(tmp_path, DESIGNS, broken)
    proc = sts_reach("compare", "--pool", str(pool_file), "--store", str(copy), "--serial", "--out",
                     str(tmp_path / "report"))
    out = json.loads(proc.stdout)
    assert out["designs"]["riccati fails"]["status"] == "failed"
    assert "Riccati equation (eq:Ric) failed" in out["designs"]["riccati fails"]["reason"]
    assert out["designs"]["unreachable pose"]["status"] == "failed"
    assert "motion.final_pose: the plan" in out["designs"]["unreachable pose"]["reason"]
    assert "leaves the reach of the legs" in out["designs"]["unreachable pose"]["reason"]
    assert [out["designs"][n]["status"] for n in pool.names] == ["analysed"] * 3
    assert "failed: riccati fails, unreachable pose" in proc.stderr
    rk = xr.open_zarr(copy, group="ranking", consolidated=False)
    assert list(rk.status.values) == [0, 0, 0, 1, 1]
    assert list(rk["rank"].values[3:]) == [0, 0] and sorted(rk["rank"].values[:3]) == [1, 2, 3]
    md = (tmp_path / "report" / "summary.md").read_text()
    assert md.splitlines()[2].startswith("**3 of 5 designs analysed**; **failed: riccati fails, unreachable pose**")
    assert "- **riccati fails**: RuntimeError: Riccati equation (eq:Ric) failed" in md
    for png in ("compare_x.png", "compare_y.png", "compare_u.png", "tradeoff.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000
    # a failed baseline: the metrics are normalised by the best design's instead, and the ranking says so
    pool_file.write_text(pool_file.read_text() + '\n[compare]\nbaseline = "riccati fails"\n')
    run_comparison(load_pool(pool_file), copy, SerialExecutor(), log=lambda m: None)
    rk = xr.open_zarr(copy, group="ranking", consolidated=False)
    assert rk.attrs["baseline"] == "riccati fails" and rk.attrs["normalise"] == "best"
    assert np.all(np.isfinite(rk.score.values[:3])) and np.all(rk.oa_normalised.values[:3] >= 1.0)


@pytest.mark.parametrize("design, message", [
    ('name = "a"\nQscale = 2.0', "design 4 ('a'): key 'Qscale': unknown (known: name, note, Q, R, S"),
    ('name = "a"\nR = [[1.0, 0.0], [0.0, 1.0]]', "design 4 ('a'): key R: expected a 4x4 matrix or 4 diagonal entries, "
                                                 "got shape (2, 2)"),
    ('name = "a"\nR = [1.0, -1.0, 1.0, 1.0]', "design 4 ('a'): key R: must be positive definite (smallest eigenvalue -1)"),
    ('name = "a"\nR_scale = [1.0, 0.0, 1.0, 1.0]', "design 4 ('a'): key R_scale: factors must be positive and finite"),
    ('name = "paper"', "design 4 ('paper'): key 'name': the name is already used by design 1"),
    ('name = "a"\ngain = "authors-tcst"\nQ_scale = 2.0', "design 4 ('a'): key Q_scale: a tabulated gain replaces the LQR"),
])
def test_bad_pool_files_are_refused_naming_the_entry_and_key_before_any_work(tmp_path, design, message):
    pool_file = write_pool(tmp_path, DESIGNS, f"\n[[design]]\n{design}\n")
    with pytest.raises(PoolError) as err:
        load_pool(pool_file)
    assert message in str(err.value)
    assert str(pool_file) in str(err.value)
    store = tmp_path / "never.zarr"
    proc = sts_reach("compare", "--pool", str(pool_file), "--store", str(store), "--serial", check=False)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not store.exists()


def test_every_mistake_of_a_pool_file_is_its_own_line(tmp_path):
    """A pool of designs only (the shipped metrics apply) with three mistakes, two in one design and one
    structural: each reported on its own line, naming the design and the key; nothing computed."""
    (tmp_path / "p.toml").write_text('[compare]\ncombine = "mean"\n\n[[design]]\nname = "a"\nQ_scale = "big"\n\n'
                                     '[[design]]\nname = "b"\nR_scale = -1\nbogus = 3\n')
    store = tmp_path / "never.zarr"
    proc = sts_reach("compare", "--pool", str(tmp_path / "p.toml"), "--store", str(store), "--serial", check=False)
    assert proc.returncode == 2 and not store.exists()
    where = f"sts-reach compare: pool error: {tmp_path / 'p.toml'}"
    assert proc.stderr.strip().splitlines() == [
        f'{where}: compare.combine: expected "sum" or "max", got \'mean\'',
        f"{where}: design 1 ('a'): key Q_scale: expected a positive number or 6 positive factors, got 'big'",
        f"{where}: design 2 ('b'): key 'bogus': unknown (known: name, note, Q, R, S, Q_scale, R_scale, S_scale, "
        "input_weights, final_com, final_theta2_deg, gain, gain_file)",
        f"{where}: design 2 ('b'): key R_scale: factors must be positive and finite, got -1"]
    (tmp_path / "p.toml").write_bytes(b'[[design]]\nname = "caf\xe9"\n')  # Latin-1, not UTF-8
    proc = sts_reach("compare", "--pool", str(tmp_path / "p.toml"), "--store", str(store), "--serial", check=False)
    assert proc.returncode == 2 and not store.exists()
    assert proc.stderr.strip().splitlines() == [f"{where}: not a UTF-8 text file (a pool is TOML)"]
    # the same designs without their mistakes: the shipped pool's metrics rank them
    (tmp_path / "p.toml").write_text('[[design]]\nname = "a"\nQ_scale = 2.0\n\n[[design]]\nname = "b"\n')
    assert [m.name for m in load_pool(tmp_path / "p.toml").metrics] == [m.name for m in load_pool().metrics]


def test_bad_metrics_and_run_sections_are_refused(tmp_path):
    bad_metric = RUN.replace('components = ["tau_s"]', 'components = ["tau_x"]') + DESIGNS
    (tmp_path / "m.toml").write_text(bad_metric)
    with pytest.raises(PoolError, match=r"metric 3 \('shoulder torque'\): key 'components': expected names among "
                                        r"tau_h, tau_s, F_x, F_y, got \['tau_x'\]"):
        load_pool(tmp_path / "m.toml")
    (tmp_path / "r.toml").write_text(RUN.replace("samples = 12,", "samples = -3,") + DESIGNS)
    with pytest.raises(PoolError, match=r"run\.sampling\.samples: must be at least 2, got -3"):
        load_pool(tmp_path / "r.toml")


def test_a_generated_pool_is_a_latin_hypercube_of_diagonal_scalings(tmp_path):
    gen = '\n[generate]\ncount = 6\nseed = 3\nQ_scale = [0.1, 10.0]\nR_scale = [0.5, 2.0]\n'
    pool = load_pool(write_pool(tmp_path, DESIGNS, gen))
    made = [d for d in pool.designs if d.name.startswith("lhs-")]
    assert [d.name for d in made] == [f"lhs-{i:04d}" for i in range(6)]
    q = np.array([d.entry["Q_scale"] for d in made])
    r = np.array([d.entry["R_scale"] for d in made])
    assert q.shape == (6, 6) and r.shape == (6, 4)
    assert np.all((q >= 0.1) & (q <= 10.0)) and np.all((r >= 0.5) & (r <= 2.0))
    # a Latin hypercube: in every coordinate, one design per sixth of the (log) range
    strata = np.floor(6 * np.log10(q / 0.1) / 2.0).astype(int)
    assert all(sorted(col) == list(range(6)) for col in strata.T)
    assert len({d.key for d in made}) == 6
    again = load_pool(write_pool(tmp_path, DESIGNS, gen, name="again.toml"))
    assert [d.key for d in again.designs] == [d.key for d in pool.designs]


def test_on_dask_from_python_the_comparison_is_bit_identical_to_the_serial_one(compared, tmp_path):
    """compare_pool on a local cluster of 2 workers (several designs' phases at once, one batch of
    integrations) gives the same bytes as the serial run of the module's fixture."""
    from workflow import compare_pool

    folder, pool, store, _ = compared
    tree = compare_pool(write_pool(tmp_path, DESIGNS), tmp_path / "dask.zarr", workers=2)
    assert list(tree["ranking"]["controller"].values) == list(pool.names)
    for d in pool.designs:
        for group in ("samples", "validation", "bounds", "convergence", "falsified"):
            a, b = group_arrays(store / "designs" / d.key, group), group_arrays(tmp_path / "dask.zarr" / "designs" / d.key,
                                                                                group)
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{d.name}/{group}/{k}")
    for group in ("bounds", "hull", "ranking"):
        a, b = group_arrays(store, group), group_arrays(tmp_path / "dask.zarr", group)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{group}/{k}")


def test_status_and_report_understand_a_comparison_store(compared, tmp_path):
    folder, pool, store, _ = compared
    proc = sts_reach("status", "--store", str(store))
    status = json.loads(proc.stdout)
    assert status["kind"] == "comparison" and status["complete"]
    assert {d.key for d in pool.designs} <= set(status["designs"])
    assert {status["designs"][d.key]["design"] for d in pool.designs} == set(pool.names)
    assert all(status["designs"][d.key]["complete"] for d in pool.designs)
    sts_reach("report", "--store", str(store), "--out", str(tmp_path / "r"))
    md = (tmp_path / "r" / "summary.md").read_text()
    assert md.startswith("# sts-reach compare\n\n**3 of 3 designs analysed**.")
    assert "| 1 | " in md and "Spearman ρ" in md


def test_one_configuration_under_two_names_is_refused_and_a_note_must_be_text(tmp_path):
    twice = '\n[[design]]\nname = "Q ten"\nQ_scale = 10.0\nnote = "the same as Q x10"\n'
    with pytest.raises(PoolError, match=r"design 4 \('Q ten'\): the same controller as design 2 \('Q x10'\): give it "
                                        r"once"):
        load_pool(write_pool(tmp_path, DESIGNS, twice))
    with pytest.raises(PoolError, match=r"design 4 \('dated'\): key 'note': expected a string, got "
                                        r"datetime.date\(2026, 12, 15\)"):
        load_pool(write_pool(tmp_path, DESIGNS, '\n[[design]]\nname = "dated"\nnote = 2026-12-15\n'))
    gen = '\n[generate]\ncount = 2\nseed = 1\nQ_scale = [2.0, 2.0]\n'  # a range of one point: twice the same
    with pytest.raises(PoolError, match=r"\[generate\] design 2 \('lhs-0001'\): the same controller as "
                                        r"\[generate\] design 1 \('lhs-0000'\)"):
        load_pool(write_pool(tmp_path, DESIGNS, gen))


def test_shared_weights_and_a_tabulated_gain_do_not_clash(tmp_path):
    """A shared [lqr] R does not apply to the gain design, and a shared gain not to a weights design."""
    shared_R = RUN.replace("[run]\n", "[run]\nlqr = { R = [0.5, 0.02, 0.2, 0.2] }\n", 1)
    (tmp_path / "r.toml").write_text(shared_R + DESIGNS)
    pool = load_pool(tmp_path / "r.toml")
    assert [d.error for d in pool.designs] == [None] * 3
    assert "R" not in pool.design("authors TCST").config["lqr"]
    assert pool.design("paper").config["lqr"]["R"] == [0.5, 0.02, 0.2, 0.2]
    shared_gain = RUN.replace("[run]\n", '[run]\nlqr = { gain = "authors-tcst" }\n', 1)
    (tmp_path / "g.toml").write_text(shared_gain + '\n[[design]]\nname = "tcst"\n\n[[design]]\nname = "weights"\n'
                                     'Q_scale = 2.0\n')
    pool = load_pool(tmp_path / "g.toml")
    assert [d.error for d in pool.designs] == [None, None]
    assert "gain" not in pool.design("weights").config["lqr"] and pool.design("tcst").config["lqr"]["gain"]


def test_command_line_mistakes_are_configuration_errors_not_the_pool_files(tmp_path):
    pool_file = write_pool(tmp_path, DESIGNS)
    proc = sts_reach("compare", "--pool", str(pool_file), "--samples", "1", "--serial", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == ("sts-reach compare: configuration error: sampling.samples: must be "
                                                    "at least 2, got 1")


def test_diverging_trajectories_and_an_unchecked_design_are_reported_as_such(tmp_path):
    """Refinement off (bounds not checked, said so), normalise = "none" (said so), and a design whose
    trajectories fail to integrate (a huge gain): marked failed after its integrations, the other ranked."""
    t = np.linspace(0.0, 0.5, 51)
    np.savez(tmp_path / "huge.npz", t=t, K=np.full((51, 4, 6), 1e150))
    run = RUN.replace("falsification = { starts = 2, max_calls = 4 }", "falsification = { enabled = false }")
    (tmp_path / "p.toml").write_text(run + '\n[compare]\nnormalise = "none"\n\n[[design]]\nname = "paper"\n\n'
                                     '[[design]]\nname = "diverges"\ngain_file = "huge.npz"\n')
    proc = sts_reach("compare", "--pool", str(tmp_path / "p.toml"), "--store", str(tmp_path / "s.zarr"), "--serial",
                     "--out", str(tmp_path / "rep"))
    out = json.loads(proc.stdout)
    assert out["designs"]["diverges"]["status"] == "failed"
    assert out["designs"]["diverges"]["reason"].startswith("24 of 24 trajectories failed to integrate (samples: 12, "
                                                           "validation: 12)")
    assert out["designs"]["paper"]["status"] == "analysed"
    md = (tmp_path / "rep" / "summary.md").read_text().splitlines()
    assert md[2] == "**1 of 2 designs analysed**; **failed: diverges** (reasons below)."
    assert md[3] == ("**Bounds not checked** (the refinement is off, so no search for trajectories leaving them) for: "
                     "paper.")
    assert md[4].startswith("**Designs that violate a requirement**") and "paper (theta1 upright at tf)" in md[4]
    assert "the metrics in their own units, not normalised" in md[5]
    rk = xr.open_zarr(tmp_path / "s.zarr", group="ranking", consolidated=False)
    assert list(rk.confirmed.values) == [-1, -1] and list(rk["rank"].values) == [1, 0]


def test_a_pool_of_which_nothing_can_be_analysed_exits_5(tmp_path):
    (tmp_path / "p.toml").write_text(RUN + '\n[[design]]\nname = "riccati fails"\nS = [1e200, 1e200, 1e200, 1e200, '
                                     '1e200, 1e200]\n')
    proc = sts_reach("compare", "--pool", str(tmp_path / "p.toml"), "--store", str(tmp_path / "s.zarr"), "--serial",
                     "--out", str(tmp_path / "rep"), check=False)
    assert proc.returncode == 5
    assert proc.stderr.strip().splitlines()[-1] == "sts-reach compare: 0 of 1 designs analysed; failed: riccati fails"
    assert (tmp_path / "rep" / "summary.md").read_text().startswith("# sts-reach compare\n\n**No design could be "
                                                                    "analysed.**")
    status = json.loads(sts_reach("status", "--store", str(tmp_path / "s.zarr"), check=False).stdout)
    assert status["complete"] is False and status["ranking"]["failed_designs"] == ["riccati fails"]


def test_a_requirements_margin_ranks_and_a_violating_design_is_marked_with_its_counterexample(compared, tmp_path):
    """A [[metric]] naming a requirement ranks by its shortfall −ρ̲ from each design's final bounds, divided by the
    magnitude of the baseline's; the ranking marks each design's verdict and counterexample as its own
    requirements group states them, and the report lists them."""
    from sts_core.requirements import bounds_margin
    from workflow.design.compare_report import comparison_report

    folder, _, store, _ = compared
    shutil.copytree(store, tmp_path / "r.zarr")
    extra = ('\n[[metric]]\nname = "upright"\nrequirement = "theta1 within 0.5 deg of the reference at tf"\n'
             'group = "loads"\n')
    pool = load_pool(write_pool(tmp_path, extra, DESIGNS))
    run_comparison(pool, tmp_path / "r.zarr", SerialExecutor(), log=lambda m: None)
    rk = xr.open_zarr(tmp_path / "r.zarr", group="ranking", consolidated=False).load()
    req = next(r for r in pool.shared.requirements if r.name == "theta1 within 0.5 deg of the reference at tf")
    shortfall = []
    for d in pool.designs:
        path = tmp_path / "r.zarr" / "designs" / d.key
        f = xr.open_zarr(path, group="falsified", consolidated=False).load()
        ref = xr.open_zarr(path, group="reference", consolidated=False).load()
        stack = lambda ds, fmt: np.concatenate([ds[fmt.format(s)].values for s in "xyu"], axis=1)  # noqa: E731
        t = ref.time.values
        shortfall.append(-bounds_margin(req, stack(f, "{}_lower"), stack(f, "{}_upper"), stack(ref, "{}_hat"), t)[0])
        own = xr.open_zarr(path, group="requirements", consolidated=False).load()
        for name in own.requirement.values:
            mine = rk.sel(controller=d.name, requirement=name)
            assert str(mine.requirement_verdict.values) == str(own.verdict.sel(requirement=name).values)
            np.testing.assert_array_equal(mine.counterexample_p.values, own.counterexample_p.sel(requirement=name).values)
    np.testing.assert_allclose(rk.oa_metric.sel(metric="upright").values, shortfall, rtol=1e-12)
    np.testing.assert_allclose(rk.oa_normalised.sel(metric="upright").values,
                               np.array(shortfall) / abs(shortfall[0]), rtol=1e-12)
    assert "violated" in rk.requirement_verdict.values  # θ1 is not upright at 0.5 s
    comparison_report(tmp_path / "r.zarr", tmp_path / "report")
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "**Designs that violate a requirement**" in md and "## Requirements per design" in md
    assert "shortfall of 'theta1 within 0.5 deg of the reference at tf'" in md


def test_a_metric_naming_no_requirement_of_the_run_is_refused(tmp_path):
    bad = '\n[[metric]]\nname = "nope"\nrequirement = "no such"\n\n[[metric]]\nname = "both"\nrequirement = "x"\nvariable = "x"\n'
    with pytest.raises(PoolError) as err:
        load_pool(write_pool(tmp_path, bad, DESIGNS))
    lines = str(err.value).splitlines()
    assert any("metric 4 ('nope'): key 'requirement': expected the name of one of the run's requirements" in l
               for l in lines)
    assert any("metric 5 ('both'): key 'variable': a requirement's margin is read as the requirement says" in l
               for l in lines)


def test_a_designs_whole_analysis_as_one_task_leaves_no_configuration_cached(tmp_path):
    """analyse_design (a search's task per design) leaves load_config's cache empty: a worker that analyses
    hundreds of designs would otherwise hold 64 configurations, 25-35 MB each for STS."""
    from workflow.config import RunConfig
    from workflow.design.compare import analyse_design
    from workflow.run.tasks import load_config

    config = RunConfig.from_dict({"problem": {"system": "pendulum"}, "falsification": {"enabled": False},
                                  "sampling": {"samples": 4, "chunk_size": 4, "validation_samples": 0,
                                               "corners": False}})
    load_config.cache_clear()
    out = analyse_design(str(tmp_path / "d.zarr"), config.to_json())
    assert out["status"] == "analysed", out["reason"]
    assert out["computed_chunks"] == {"samples": 1}
    assert load_config.cache_info().currsize == 0
