"""A model file's pools and searches as a user writes them: the README's pool of the tracker's gains, run as
the README says, and the pendulum's shipped pool and search, their model file found beside them."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sts_core.systems.models import __file__ as MODELS_INIT
from storage.store import store_attrs
from workflow.design.pool import PoolError, load_pool
from workflow.design.tune import SearchError, load_search, resolve_search

REPO = Path(__file__).resolve().parents[3]
MODELS = Path(MODELS_INIT).parent


def _readme_block(language: str, first_line: str) -> str:
    blocks = re.findall(rf"^```{language}\n(.*?)^```", (REPO / "README.md").read_text(encoding="utf-8"), re.M | re.S)
    return next(b for b in blocks if b.splitlines()[0].startswith(first_line))


def test_the_readmes_pool_compares_the_trackers_own_gains(tmp_path):
    """tracker.py and pool.toml saved from the README side by side, `sts-reach compare --pool pool.toml` run
    where they are: both designs analysed, each with its own KP, ranked by the tracker's requirement."""
    (tmp_path / "tracker.py").write_text(_readme_block("python", "# tracker.py"))
    (tmp_path / "pool.toml").write_text(_readme_block("toml", "# pool.toml"))
    proc = subprocess.run([sys.executable, "-m", "workflow.cli", "compare", "--pool", "pool.toml", "--samples", "20",
                           "--serial", "--out", "rep"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [d["status"] for d in out["designs"].values()] == ["analysed", "analysed"]
    kp = {name: json.loads(store_attrs(tmp_path / "sts-reach-compare.zarr" / "designs" / d["key"])["config"])
          ["model"].get("design", {}).get("KP") for name, d in out["designs"].items()}
    assert kp == {"nominal": None, "stiff": 40.0}  # nominal: the model's own KP = 10
    rk = xr.open_zarr(tmp_path / "sts-reach-compare.zarr", group="ranking", consolidated=False).load()
    assert list(rk.metric.values) == ["shortfall of position within 15 cm"]
    margins = rk.requirement_margin_upper.sel(requirement="position within 15 cm").values
    assert np.all(margins > 0) and margins[0] != margins[1]  # both hold, by different margins
    np.testing.assert_array_equal(rk["rank"].values, rk.mc_rank.values)


def test_the_pendulums_pool_and_search_name_its_design_variables_and_find_their_model():
    """The shipped pool and search read as `compare` and `tune` read them: the model file beside them, each
    design's values on the model's design variables (omega_c, zeta_c), the metrics on its own signals."""
    pool = load_pool(MODELS / "pendulum_pool.toml")
    assert [d.name for d in pool.designs] == ["nominal", "soft", "stiff", "very stiff", "underdamped", "overdamped"]
    assert {d.name: d.config.data["model"].get("design", {}) for d in pool.designs}["very stiff"] == {"omega_c": 40.0}
    assert pool.designs[0].config.description.states.names == ("theta", "omega")
    assert [m.name for m in pool.metrics] == ["angle over the swing", "bob at tf", "torque"]
    search = resolve_search(load_search(MODELS / "pendulum_search.toml"))
    assert sorted(search.space) == ["omega_c", "zeta_c"]


def test_a_pool_whose_model_file_is_not_beside_it_names_the_path(tmp_path):
    text = (MODELS / "pendulum_pool.toml").read_text()
    (tmp_path / "pool.toml").write_text(text)
    with pytest.raises(PoolError, match=r"run\.problem\.model: \S*/pendulum\.py: cannot read the model file"):
        load_pool(tmp_path / "pool.toml")
    (tmp_path / "search.toml").write_text((MODELS / "pendulum_search.toml").read_text())
    with pytest.raises(SearchError, match=r"run\.problem\.model: \S*/pendulum\.py: cannot read the model file"):
        resolve_search(load_search(tmp_path / "search.toml"))


def test_a_searched_value_at_the_face_of_the_cube_is_its_ranges_end():
    """The local search clips its points to [0, 1]: u = 1 of the pendulum's ωc range [2, 40] is 40, not the power's
    40.000000000000014, which the pool refused as outside the range (and stopped the search)."""
    search = resolve_search(load_search(MODELS / "pendulum_search.toml"))
    for dim in search.dimensions:
        assert dim.low <= dim.value(0.0) < dim.value(1.0) <= dim.high
    assert search.dimensions[0].value(1.0) == 40.0
    entry = search.entry(np.ones(len(search.dimensions)), "corner")
    load_pool_entry = {**search.tables, "design": [{"name": "nominal"}, entry]}
    from workflow.design.pool import pool_from_tables

    pool = pool_from_tables(load_pool_entry, "the search", MODELS, describe=False)
    assert pool.names == ("nominal", "corner")
