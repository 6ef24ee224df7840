"""A sample whose integration fails is recorded in the store and excluded from the bounds with a
warning that counts it — never silently dropped."""

import numpy as np
import pytest
import xarray as xr

import workflow.run.tasks as tasks
from sts_core import Status
from workflow.config import RunConfig
from workflow.run.executors import SerialExecutor
from workflow.run.pipeline import run_analysis


def test_failed_sample_is_recorded_and_excluded(tmp_path, monkeypatch):
    config = RunConfig.from_dict({"sampling": {"samples": 12, "chunk_size": 6, "validation_samples": 0,
                                               "corners": False}, "falsification": {"enabled": False}})
    real = tasks.simulate
    p_bad = None

    def failing(cfg, p, sensitivities):
        """The real integration, with the first sample of the second chunk failed as a collapsing step would."""
        sol = real(cfg, p, sensitivities)
        if sensitivities and p_bad is not None and np.any(np.all(p == p_bad, axis=1)):
            k = int(np.flatnonzero(np.all(p == p_bad, axis=1))[0])
            sol.status[k] = Status.STEP_SIZE_COLLAPSE
            sol.x[k, 200:] = np.nan
            sol.S_x[k, 200:] = np.nan
        return sol

    from sts_core import latin_hypercube

    p_bad = latin_hypercube(config.box, 12, config["sampling"]["seed"])[6]
    monkeypatch.setattr(tasks, "simulate", failing)
    with pytest.warns(RuntimeWarning, match="1 sample\\(s\\) of P_b failed"):
        record = run_analysis(config, tmp_path / "s.zarr", SerialExecutor(), log=lambda m: None)
    assert record.failed_samples == 1
    samples = xr.open_zarr(tmp_path / "s.zarr", group="samples", consolidated=False)
    assert samples.status.values.tolist() == [0] * 6 + [int(Status.STEP_SIZE_COLLAPSE)] + [0] * 5
    bounds = xr.open_zarr(tmp_path / "s.zarr", group="bounds", consolidated=False)
    ok = samples.S_x.values[samples.status.values == 0]
    np.testing.assert_array_equal(bounds.S_x_lower.values, ok.min(axis=0))
    np.testing.assert_array_equal(bounds.S_x_upper.values, ok.max(axis=0))
    assert bounds.attrs["failed_samples"] == 1
    gsa = xr.open_zarr(tmp_path / "s.zarr", group="sensitivity", consolidated=False)  # the failed sample left out
    assert gsa.attrs["n_samples"] == 11
    np.testing.assert_allclose(gsa.dgsm_x.values, np.mean(ok**2, axis=0), rtol=1e-12)


def test_nested_sampled_bounds_from_stored_chunk_bounds_equal_those_of_the_stored_sensitivities(tmp_path, monkeypatch):
    """The convergence study's nested sets (N = 50, 100, 130) over chunks of 40: whole chunks combine the
    bounds their tasks stored, parts of chunks are reduced from S_x, and each N's bounds are NumPy's min
    and max over the stored S^x, S^y and S^u of its successful samples, bit for bit. One failed sample
    in the first chunk, and a last chunk in which every sample failed (its stored bounds are NaN)."""
    from sts_core import latin_hypercube
    from workflow.run.pipeline import open_store, sampled_sensitivity_bounds

    config = RunConfig.from_dict({"sampling": {"samples": 130, "chunk_size": 40, "validation_samples": 0,
                                               "corners": False}, "falsification": {"enabled": False}})
    P = latin_hypercube(config.box, 130, config["sampling"]["seed"])
    bad = {3, *range(120, 130)}
    real = tasks.simulate

    def failing(cfg, p, sensitivities):
        sol = real(cfg, p, sensitivities)
        for k, row in enumerate(p if sensitivities else []):
            if int(np.flatnonzero(np.all(P == row, axis=1))[0]) in bad:
                sol.status[k] = Status.STEP_SIZE_COLLAPSE
                sol.x[k, 100:] = np.nan
                sol.S_x[k, 100:] = np.nan
        return sol

    monkeypatch.setattr(tasks, "simulate", failing)
    with pytest.warns(RuntimeWarning, match="11 sample\\(s\\) of P_b failed"):
        run_analysis(config, tmp_path / "s.zarr", SerialExecutor(), log=lambda m: None)
    samples = xr.open_zarr(tmp_path / "s.zarr", group="samples", consolidated=False)
    assert np.all(np.isnan(samples.S_x_chunk_lower.values[3])) and np.all(np.isfinite(samples.S_x_chunk_lower.values[:3]))

    d = config.description
    x, S_x, status = samples.x.values, samples.S_x.values, samples.status.values
    nested, n_failed = sampled_sensitivity_bounds(config, open_store(config, tmp_path / "s.zarr"), SerialExecutor(),
                                                  [50, 100, 130])
    assert n_failed == 11
    for N, bounds in zip([50, 100, 130], nested):
        ok = status[:N] == 0
        S = d.stacked_sensitivities(x[:N][ok], S_x[:N][ok], P[:N][ok])
        for sym, sl in d.slices.items():
            np.testing.assert_array_equal(bounds[sym][0], S[:, :, sl].min(axis=0), err_msg=f"N = {N}, S^{sym} lower")
            np.testing.assert_array_equal(bounds[sym][1], S[:, :, sl].max(axis=0), err_msg=f"N = {N}, S^{sym} upper")
