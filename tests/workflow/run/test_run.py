"""End to end through the command line, resume after a killed run, refusals."""

import json
import shutil

import numpy as np
import xarray as xr

from sts_core import integrate, latin_hypercube
from workflow.config import RunConfig

from ..conftest import sts_reach


def _open(store, group):
    return xr.open_zarr(store, group=group, consolidated=False)


def test_end_to_end_on_a_local_cluster(tmp_path, small_config):
    store = tmp_path / "run.zarr"
    proc = sts_reach("run", "--config", str(small_config), "--store", str(store), "--workers", "2", "--no-report")
    record = json.loads(proc.stdout)
    assert record["computed_chunks"] == {"samples": 3, "validation": 2}
    assert "dashboard http://127.0.0.1:" in proc.stderr

    config = RunConfig.from_file(small_config)
    root = xr.open_zarr(store, consolidated=False)
    assert root.attrs["config_hash"] == config.hash
    assert json.loads(root.attrs["config"]) == config.identity  # the configuration without its requirements

    samples = _open(store, "samples")
    assert samples.S_x.dims == ("sample", "time", "state", "param")
    assert samples.S_x.shape == (24, 351, 6, 12)
    assert list(samples.param.values) == ["m1", "m2", "m3", "I1", "I2", "I3", "l1", "l2", "l3", "lc1", "lc2", "lc3"]
    for name in ("x", "S_x", "p", "status"):
        assert samples[name].attrs["units"] and samples[name].attrs["long_name"]
    assert np.all(_open(store, "samples/completion").chunk_complete.values == 1) and np.all(samples.status.values == 0)

    # The store against sts_core computed directly: the second chunk, bit for bit.
    pr = config.problem
    P = latin_hypercube(pr.box, 24, config["sampling"]["seed"])
    np.testing.assert_array_equal(samples.p.values, P)
    direct = integrate(pr.closed_loop, P[8:16], pr.t_eval, rtol=pr.rtol, atol=pr.atol)
    np.testing.assert_array_equal(samples.S_x.values[8:16], direct.S_x)
    np.testing.assert_array_equal(samples.x.values[8:16], direct.x)

    bounds = _open(store, "bounds")
    np.testing.assert_array_equal(bounds.S_x_lower.values, samples.S_x.values.min(axis=0))
    np.testing.assert_array_equal(bounds.S_x_upper.values, samples.S_x.values.max(axis=0))
    for sym in ("x", "y", "u"):
        lo, up = bounds[f"{sym}_lower"].values, bounds[f"{sym}_upper"].values
        assert np.all(np.isfinite(lo)) and np.all(lo <= up)
    ref = _open(store, "reference")
    # the nominal lies inside its over-approximation
    assert np.all(bounds.x_lower.values <= ref.x_hat.values + 1e-12)
    assert np.all(ref.x_hat.values <= bounds.x_upper.values + 1e-12)

    validation = _open(store, "validation")
    assert validation.y.dims == ("sample", "time", "output") and validation.u.shape == (16, 351, 4)

    # `report` on the finished store: every figure and both summaries.
    out = tmp_path / "report"
    sts_reach("report", "--store", str(store), "--out", str(out))
    for name in ("states", "outputs", "com_position", "com_velocity", "inputs", "dzeta_effect"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config_hash"] == config.hash and summary["vertices"]["distinct"] > 0
    assert {"claim", "paper", "ours", "holds"} <= set(summary["claims"][0])
    assert summary["containment"]["x"]["n_samples"] == 16
    assert "| claim | paper | ours |" in (out / "summary.md").read_text()

    # Containment is read chunk by chunk (2 chunks of 8) and equals it on the whole array at once;
    # figures from a subset of 5 trajectories leave the containment numbers as they are.
    from sts_core.validation import containment
    from workflow.report import run_report

    V = validation.x.values
    tol = {k: config["trust"][k] for k in ("rtol", "atol")}  # the report's containment tolerance
    whole = containment(V, bounds.x_lower.values, bounds.x_upper.values, names=list(bounds.state.values), **tol).to_dict()
    assert summary["containment"]["x"] == json.loads(json.dumps(whole))
    run_report(store, tmp_path / "subset", max_figure_samples=5)
    subset = json.loads((tmp_path / "subset" / "summary.json").read_text())
    assert subset["containment"] == summary["containment"] and subset["n_validation"] == 16
    assert any("drawn from 5 of the 16" in n for n in subset["notes"])

    # Re-running a finished store computes nothing.
    again = json.loads(sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial",
                                 "--no-report").stdout)
    assert again["computed_chunks"] == {"samples": 0, "validation": 0}


def test_killed_run_resumes_with_only_the_missing_chunks(tmp_path, small_config, reference_store):
    whole, broken = reference_store, tmp_path / "broken.zarr"  # whole: the uninterrupted serial run of SMALL
    # Kill the run for real, between the data of samples chunk 1 and its completion record.
    proc = sts_reach("run", "--config", str(small_config), "--store", str(broken), "--serial", "--no-report",
                     env={"STS_REACH_DIE_AT": "chunk:samples:1:data"}, check=False)
    assert proc.returncode == 99
    assert list(_open(broken, "samples/completion").chunk_complete.values) == [1, 0, 0]
    resumed = json.loads(sts_reach("run", "--config", str(small_config), "--store", str(broken), "--serial",
                                   "--no-report").stdout)
    # chunk 0 kept; chunk 1 (data without record) and chunk 2 recomputed; validation done before (the
    # simulation chunks go first)
    assert resumed["computed_chunks"] == {"samples": 2, "validation": 0}
    a, b = _open(whole, "bounds").load(), _open(broken, "bounds").load()
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


def test_a_store_of_another_configuration_is_refused(tmp_path, small_config, reference_store):
    store = tmp_path / "run.zarr"
    shutil.copytree(reference_store, store)  # a finished serial run of small_config (SMALL), changed below
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    proc = sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report",
                     "--samples", "32", check=False)
    assert proc.returncode == 3
    assert "another configuration" in proc.stderr and "sampling.samples: stored 24, requested 32" in proc.stderr
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before

    # a store of another schema version: refused by `run` and by `status`, left as it is
    import zarr

    zarr.open_group(store, mode="r+").attrs["schema_version"] = 1
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    proc = sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report", check=False)
    assert proc.returncode == 3 and "schema version 1" in proc.stderr
    proc = sts_reach("status", "--store", str(store), check=False)
    assert proc.returncode == 2 and "schema version 1" in proc.stderr
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before


def test_bad_configuration_is_refused_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sampling]\nsampels = 10\n")
    proc = sts_reach("run", "--config", str(bad), "--store", str(tmp_path / "s.zarr"), "--serial", check=False)
    assert proc.returncode == 2 and "sampling.sampels: unknown key" in proc.stderr
    bad.write_text("[motion]\ntf = -1.0\n")
    proc = sts_reach("run", "--config", str(bad), "--store", str(tmp_path / "s.zarr"), "--serial", check=False)
    assert proc.returncode == 2 and "motion.tf" in proc.stderr
    assert not (tmp_path / "s.zarr").exists()  # refused before any work
