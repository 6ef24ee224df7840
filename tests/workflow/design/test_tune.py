"""``sts-reach tune``: a search over the LQR's weights, screened, promoted and confirmed as one store.

A space of 10 factors (the diagonals of Q and R) on a 0.5 s horizon: 6 designs screened at 8 samples,
the best half re-analysed at 16, the best 2 confirmed with the shared run configuration (12 + 12
samples, the refinement, the holdout bound) beside the paper's design and the authors' TCST controller.
Run once per module; the other tests copy its store."""

from __future__ import annotations

import json
import shutil
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from workflow.design.tune import load_search, resolve_search, run_tune
from workflow.run.executors import SerialExecutor

from ..conftest import sts_reach
from .test_compare import RUN, THETA1_METRIC, assert_groups_equal, tree_digest

SEARCH = """
[space]
Q_scale = [0.5, 2.0]
R_scale = [0.5, 2.0]

[budget]
designs = 6
seed = 1

[fidelity]
screen = 8
rungs = [16]
keep = 0.5
finalists = 2
""" + RUN.replace(THETA1_METRIC, "")  # the comparison's run and metrics but θ1's
SCREEN, RUNG = "screen (N = 8)", "rung (N = 16)"
REFS = ["paper", "authors TCST"]  # the STS plug-in's references (asserted below from the resolved search)
ARRAYS = ("design_value", "score", "group_score", "oa_metric", "design_key", "finalist")


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tune")
    (folder / "search.toml").write_text(SEARCH)
    search = load_search(folder / "search.toml")
    store = folder / "s.zarr"
    record = run_tune(search, store, SerialExecutor(), log=lambda m: None)
    return folder, search, store, record


def screen_of(store: Path) -> xr.Dataset:
    return xr.open_zarr(store, group="screen", consolidated=False).load()


def deviation(store: Path, key: str, group: str) -> np.ndarray:
    """The two metrics of SEARCH by hand from a design's stored bounds and reference (NumPy, not the ranking's
    code): |CoM(tf)| of the worst-case deviation, and the largest deviation of the shoulder torque."""
    b = xr.open_zarr(store / "designs" / key, group=group, consolidated=False).load()
    ref = xr.open_zarr(store / "designs" / key, group="reference", consolidated=False).load()

    def dev(sym, dim, comp):
        hat = ref[f"{sym}_hat"].sel({dim: comp}).values
        return np.maximum(np.abs(b[f"{sym}_upper"].sel({dim: comp}).values - hat),
                          np.abs(b[f"{sym}_lower"].sel({dim: comp}).values - hat))

    return np.array([np.hypot(dev("y", "output", "xCoM")[-1], dev("y", "output", "yCoM")[-1]),
                     dev("u", "input", "tau_s").max()])


def test_the_screen_promotes_the_best_half_and_confirms_the_best_two_in_full(searched):
    folder, search, store, record = searched
    assert list(record.stages) == [SCREEN, RUNG]
    screen = screen_of(store)
    names = [str(n) for n in screen.design.values]
    assert names == REFS + [f"d{k:04d}" for k in range(6)]
    assert list(screen.stage.values) == [SCREEN, RUNG, "confirm"]
    score = screen.score.to_pandas()
    searched_at_screen = score.loc[names[2:], SCREEN]
    promoted = list(searched_at_screen.sort_values().index[:3])  # ceil(0.5 * 6)
    assert sorted(record.stages[RUNG]["designs"]) == sorted(REFS + promoted)
    assert score.loc[[n for n in names[2:] if n not in promoted], RUNG].isna().all()
    finalists = list(score.loc[promoted, RUNG].sort_values().index[:2])
    assert record.finalists == finalists
    assert list(screen.finalist.values) == [int(n in finalists) for n in names]
    # the screen's fidelity: 8 samples, no validation set, no refinement; the confirmation: the whole run
    for n in names[2:]:
        key = str(screen.design_key.sel(design=n, stage=SCREEN).item())
        groups = {p.name for p in (store / "designs" / key).iterdir() if p.is_dir()}
        assert {"samples", "bounds", "reference"} <= groups and not groups & {"validation", "falsified", "corners"}
        assert xr.open_zarr(store / "designs" / key, group="samples", consolidated=False).sizes["sample"] == 8
    rk = xr.open_zarr(store, group="ranking", consolidated=False).load()
    assert list(rk.controller.values) == REFS + finalists
    assert list(rk.confirmed.values) == [1, 1, 1, 1]
    assert np.all(np.isfinite(rk.epsilon.values))
    for n in finalists:
        key = str(screen.design_key.sel(design=n, stage="confirm").item())
        assert xr.open_zarr(store / "designs" / key, group="validation", consolidated=False).sizes["sample"] == 12
    # the sampled weights: log-uniform factors in [0.5, 2], the paper's design all ones, the TCST gain none
    w = screen.design_value.values
    assert np.all(w[0] == 1.0) and np.all(np.isnan(w[1])) and np.all((w[2:] >= 0.5) & (w[2:] <= 2.0))
    assert list(screen.variable.values) == [f"Q_scale[{j}]" for j in range(6)] + [f"R_scale[{j}]" for j in range(4)]
    assert list(resolve_search(search).reference_names) == REFS


def test_every_stage_score_matches_metrics_computed_by_hand_from_the_stored_bounds(searched):
    """The screen's and the rung's metrics from each design's sampled bounds, the confirmed ones from its final
    (refined) bounds, normalised by the paper's design at the same stage, weighted 1 : 2."""
    folder, search, store, record = searched
    screen = screen_of(store)
    rk = xr.open_zarr(store, group="ranking", consolidated=False).load()
    for stage in (SCREEN, RUNG, "confirm"):
        keys = screen.design_key.sel(stage=stage).to_pandas()
        keys = keys[keys != ""]
        group = "falsified" if stage == "confirm" else "bounds"
        by_hand = np.array([deviation(store, k, group) for k in keys.values])
        normalised = by_hand / by_hand[list(keys.index).index("paper")]
        score = normalised @ np.array([1.0, 2.0]) / 3.0
        np.testing.assert_allclose(screen.score.sel(stage=stage, design=list(keys.index)).values, score,
                                   rtol=1e-12, err_msg=stage)
        if stage == SCREEN:
            np.testing.assert_allclose(screen.oa_metric.sel(design=list(keys.index)).values, by_hand, rtol=1e-12)
            np.testing.assert_allclose(screen.group_score.sel(design=list(keys.index)).values, normalised,
                                       rtol=1e-12)
    # the confirmed ranking: the same numbers in compare's layout, ranked by them
    keys = screen.design_key.sel(stage="confirm", design=list(rk.controller.values)).values
    by_hand = np.array([deviation(store, k, "falsified") for k in keys])
    np.testing.assert_allclose(rk.oa_metric.values, by_hand, rtol=1e-12)
    score = (by_hand / by_hand[0]) @ np.array([1.0, 2.0]) / 3.0
    np.testing.assert_allclose(rk.score.values, score, rtol=1e-12)
    assert list(rk["rank"].values) == list(np.argsort(np.argsort(score)) + 1)


def test_a_killed_search_resumes_to_bit_identical_results(searched, tmp_path):
    folder, search, store, _ = searched
    killed = tmp_path / "killed.zarr"
    args = ("tune", "--search", str(folder / "search.toml"), "--store", str(killed), "--serial", "--no-report")
    proc = sts_reach(*args, env={"STS_REACH_DIE_AT": "chunk:samples:1:data"}, check=False)
    assert proc.returncode == 99  # died after the data of a chunk, before its record, in the screen
    assert not (killed / "screen").exists() and not (killed / "ranking").exists()
    begun = {p.name for p in (killed / "designs").iterdir() if p.is_dir()}  # the screen's first design
    assert len(begun) == 1 and begun < set(screen_of(store).design_key.sel(stage=SCREEN).values)
    sts_reach(*args)
    assert_groups_equal(store, killed, ("screen", "bounds", "hull", "ranking"))
    for key in {p.name for p in (store / "designs").iterdir() if p.is_dir()}:
        assert_groups_equal(store / "designs" / key, killed / "designs" / key, ("samples", "bounds"), f"{key}/")


def test_doubling_the_budget_computes_only_the_new_designs(searched, tmp_path):
    folder, search, store, record = searched
    copy = tmp_path / "twelve.zarr"
    shutil.copytree(store, copy)
    before = {p.name: tree_digest(p) for p in (copy / "designs").iterdir() if p.is_dir()}
    twelve = run_tune(replace(search, designs=12), copy, SerialExecutor(), log=lambda m: None)
    old, new = screen_of(store), screen_of(copy)
    assert list(new.design.values) == REFS + [f"d{k:04d}" for k in range(12)]
    # the Sobol' points are nested: the first 6 designs are the same designs
    np.testing.assert_array_equal(new.design_value.values[:8], old.design_value.values)
    np.testing.assert_array_equal(new.design_key.sel(stage=SCREEN).values[:8], old.design_key.sel(stage=SCREEN).values)
    chunks = twelve.stages[SCREEN]["computed_chunks"]
    assert {n: chunks[n] for n in list(chunks)[:8]} == {n: 0 for n in REFS + [f"d{k:04d}" for k in range(6)]}
    assert all(chunks[f"d{k:04d}"] == 2 for k in range(6, 12))  # 8 samples: 2 chunks of 6
    for stage, earlier in ((RUNG, record.stages[RUNG]["designs"]), ):
        for n, c in twelve.stages[stage]["computed_chunks"].items():
            assert (c == 0) == (n in earlier), (stage, n, c)
    for n, info in twelve.confirm.designs.items():
        assert (sum(info["computed_chunks"].values()) == 0) == (n in REFS + record.finalists), n
    for key, digest in before.items():  # nothing stored before was rewritten
        assert tree_digest(copy / "designs" / key) == digest, key


def test_the_local_search_evaluates_its_designs_at_the_screens_fidelity_and_they_join_the_ranking(searched, tmp_path):
    folder, search, store, record = searched
    copy = tmp_path / "local.zarr"
    shutil.copytree(store, copy)
    local = run_tune(replace(search, local=4), copy, SerialExecutor(), log=lambda m: None)
    assert [s for s in local.stages if s.startswith("local search")] == ["local search"]  # one stage, four designs
    found = [f"nm{k:03d}" for k in range(4)]
    # each evaluated beside the paper's at the screen's fidelity (the paper's reused)
    assert local.stages["local search"]["designs"] == ["paper", *found]
    assert local.stages["local search"]["computed_chunks"] == {"paper": 0, **{n: 2 for n in found}}
    screen = screen_of(copy)
    names = [str(n) for n in screen.design.values]
    assert names[-4:] == [f"nm{k:03d}" for k in range(4)]
    w = screen.design_value.sel(design=names[-4:]).values
    assert np.all((w >= 0.5) & (w <= 2.0))
    # two searches side by side (local.starts = 2), two evaluations each: the first round is one point of each,
    # a vertex of its initial simplex, one coordinate away from its own start among the promoted designs
    promoted = record.stages[RUNG]["designs"][2:]
    P = screen.design_value.sel(design=promoted).values

    def origins(v):
        return {promoted[k] for k in range(len(P)) if np.sum(~np.isclose(v, P[k], rtol=1e-12, atol=0)) == 1}

    assert origins(w[0]) and origins(w[1]) and origins(w[0]).isdisjoint(origins(w[1]))
    assert local.stages["local search"]["designs"] == ["paper", *found]
    keys = screen.design_key.sel(stage=SCREEN, design=names[-4:]).values
    paper = deviation(copy, str(screen.design_key.sel(stage=SCREEN, design="paper").item()), "bounds")
    by_hand = np.array([(deviation(copy, str(k), "bounds") / paper) @ np.array([1.0, 2.0]) / 3.0 for k in keys])
    np.testing.assert_allclose(screen.score.sel(stage=SCREEN, design=names[-4:]).values, by_hand, rtol=1e-12)
    # the finalists: the best by the screen's score of the promoted designs and the local search's
    candidates = record.stages[RUNG]["designs"][2:] + names[-4:]
    ranked = screen.score.sel(stage=SCREEN, design=candidates).to_pandas().sort_values()
    assert local.finalists == list(ranked.index[:2])


def test_designs_that_cannot_be_analysed_are_recorded_with_their_reason_and_the_search_goes_on(tmp_path):
    """One terminal weight from 1e-300 to 1e300 times the paper's: the Riccati solve (eq:Ric) overflows for the
    largest, and is recorded with its reason (as a closed loop that fails to integrate would be: with each sample
    on its own steps, the large design that once did now integrates); the others are analysed and confirmed."""
    (tmp_path / "s.toml").write_text(SEARCH.replace('R_scale = [0.5, 2.0]', 'S_scale = [[1, 2], [1, 2], [1, 2], '
                                                    '[1, 2], [1, 2], [1e-300, 1e300]]')
                                     .replace("designs = 6", "designs = 4").replace("rungs = [16]", "rungs = []"))
    proc = sts_reach("tune", "--search", str(tmp_path / "s.toml"), "--store", str(tmp_path / "s.zarr"), "--serial",
                     "--out", str(tmp_path / "report"))
    out = json.loads(proc.stdout)
    failed = out["stages"][SCREEN]["failed"]
    reasons = sorted(failed.values())
    assert reasons and reasons[-1].startswith("RuntimeError: Riccati equation (eq:Ric) failed: dP/dtau is not finite")
    assert all(r.startswith("8 of 8 trajectories failed to integrate (samples: 8): the closed loop diverges")
               for r in reasons[:-1])
    screen = screen_of(tmp_path / "s.zarr")
    s6 = screen.design_value.sel(variable="S_scale[5]").to_pandas()
    assert all(s6[n] > 1e10 for n in failed) and all(s6[n] < 1e10 for n in out["finalists"])
    score = screen.score.sel(stage=SCREEN).to_pandas()
    assert score[list(failed)].isna().all() and score.drop(list(failed)).notna().all()
    analysed = score.drop(list(failed))[2:]  # the searched designs that were analysed, best first
    assert sorted(out["finalists"]) == sorted(analysed.sort_values().index[:2])  # finalists = 2
    rk = xr.open_zarr(tmp_path / "s.zarr", group="ranking", consolidated=False)
    assert (rk.status.values == 0).all() and (rk.confirmed.values == 1).all()
    md = (tmp_path / "report" / "summary.md").read_text()
    (row,) = [line for line in md.splitlines() if line.startswith(f"| {SCREEN} | 6 | ")]
    assert row.endswith(f" | {len(failed)} |")  # the stage's failed designs


@pytest.mark.parametrize("edit, message", [
    (("Q_scale = [0.5, 2.0]", "Q_scale = [2.0, 2.0]"), "space.Q_scale[0]: an empty range [2, 2] (low must be below "
                                                       "high)"),
    (("R_scale = [0.5, 2.0]", "R_scale = [[0.5, 2.0], [-1.0, 2.0], [1, 2], [1, 2]]"),
     "space.R_scale[1]: the factors must be positive and finite (a weight is positive), got [-1, 2]"),
    (("designs = 6", "designs = 0"), "budget.designs: expected a whole number of at least 1, got 0"),
    (("rungs = [16]", "rungs = [4]"), "fidelity.rungs: each rung needs more samples than the one before (screen 8, "
                                      "rungs [4])"),
    (("keep = 0.5", "keep = 1.5"), "fidelity.keep: the fraction promoted at each rung, in (0, 1), got 1.5"),
    (("[budget]", "[budgets]"), "key 'budgets': unknown (known: space, budget, fidelity, local, run, metric, compare)"),
    (("Q_scale", "P_scale"), "space.P_scale: unknown (the system's design variables: Q_scale, R_scale, S_scale, input_weights)"),
])
def test_a_bad_search_file_is_one_line_naming_the_key_before_any_work(tmp_path, edit, message):
    path = tmp_path / "s.toml"
    path.write_text(SEARCH.replace(*edit))
    proc = sts_reach("tune", "--search", str(path), "--store", str(tmp_path / "s.zarr"), "--serial", check=False)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"sts-reach tune: search error: {path}: {message}"]
    assert not (tmp_path / "s.zarr").exists()


def test_a_search_file_that_is_not_text_and_a_bad_run_section_are_one_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(b"\xff\xfe[space]\n")
    proc = sts_reach("tune", "--search", str(path), "--serial", check=False)
    assert proc.stderr.splitlines() == [f"sts-reach tune: search error: {path}: not a UTF-8 text file (a search is TOML)"]
    path.write_text(SEARCH.replace("samples = 12,", "samples = -3,"))
    proc = sts_reach("tune", "--search", str(path), "--store", str(tmp_path / "s.zarr"), "--serial", check=False)
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    assert "sampling.samples" in proc.stderr and not (tmp_path / "s.zarr").exists()


def test_status_report_and_the_python_entry_point_understand_a_search_store(searched, tmp_path):
    folder, search, store, record = searched
    copy = tmp_path / "s.zarr"
    shutil.copytree(store, copy)
    status = json.loads(sts_reach("status", "--store", str(copy)).stdout)
    assert status["kind"] == "search" and status["complete"] and status["screen"] == {"present": True}
    assert len(status["designs"]) == len({str(k) for k in screen_of(store).design_key.values.ravel() if k})
    sts_reach("report", "--store", str(copy), "--out", str(tmp_path / "report"))
    md = (tmp_path / "report" / "summary.md").read_text()
    assert md.startswith("# sts-reach tune")
    best = record.finalists[0]
    rk = xr.open_zarr(store, group="ranking", consolidated=False).load()
    line = next(ln for ln in md.splitlines() if ln.startswith("The best searched design"))
    assert line.startswith(f"The best searched design, `{best}`, scores {rk.score.sel(controller=best).item():.4g} "
                           "confirmed")
    beats = rk.score.sel(controller=best).item() < rk.score.sel(controller="authors TCST").item()
    assert ("**beats the authors' TCST controller**" in line) == beats
    for png in ("screen.png", "gains.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())["search"]
    assert summary["best"]["design"] == best and summary["beats_tcst"] == beats
    assert [s["stage"] for s in summary["stages"]] == [SCREEN, RUNG]
    # the Python entry point: resumes the finished search (nothing computed) and returns its root groups
    import workflow

    tables = tomllib.loads(SEARCH)
    tree = workflow.tune(tables, copy, serial=True)
    assert set(tree.children) == {"screen", "bounds", "hull", "ranking"}
    np.testing.assert_array_equal(tree["screen"].score.values, screen_of(store).score.values)
    assert tree["ranking"].sizes["controller"] == 4


def test_the_shipped_search_and_pool_analyse_the_corners_when_confirming():
    """Comparison parity: the finalists' and the pool's designs are confirmed with the 2^12 corners, as
    `sts-reach run` is, so that "confirmed" means the same in both commands."""
    from workflow.design.pool import load_pool

    search = load_search()
    assert (search.designs, search.screen, search.rungs, search.finalists) == (256, 50, (100, 200), 3)
    assert len(resolve_search(search).labels) == 16
    pool = load_pool()
    assert all(d.config.data["sampling"]["corners"] for d in pool.designs)
    from workflow.config import RunConfig

    assert RunConfig.from_dict(search.tables.get("run")).data["sampling"]["corners"]
