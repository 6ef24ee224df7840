"""Sampled bounds (`eq:SamplingApproach`): NaN-aware, the same on NumPy, Dask and xarray inputs."""

import numpy as np
import pytest

from sts_core.bounds import combine_bounds, sampled_bounds

da = pytest.importorskip("dask.array")
xr = pytest.importorskip("xarray")


@pytest.fixture
def S():
    S = np.random.default_rng(0).normal(size=(30, 7, 3, 4))
    S[[3, 17]] = np.nan  # two failed samples
    return S


def test_numpy_min_max_ignore_failed_samples(S):
    lo, up = sampled_bounds(S)
    ok = S[~np.isnan(S).any(axis=(1, 2, 3))]
    np.testing.assert_array_equal(lo, ok.min(axis=0))
    np.testing.assert_array_equal(up, ok.max(axis=0))
    assert lo.shape == (7, 3, 4)


def test_dask_result_is_lazy_and_equals_the_eager_one(S):
    lazy = da.from_array(S, chunks=(8, 7, 3, 4))
    lo, up = sampled_bounds(lazy)
    assert isinstance(lo, da.Array) and isinstance(up, da.Array)
    np.testing.assert_array_equal(lo.compute(), sampled_bounds(S)[0])
    np.testing.assert_array_equal(up.compute(), sampled_bounds(S)[1])


def test_xarray_by_dimension_name_keeps_coordinates_and_laziness(S):
    arr = xr.DataArray(S, dims=("sample", "time", "state", "param"),
                       coords={"time": np.arange(7) * 0.1}).chunk({"sample": 10})
    lo, up = sampled_bounds(arr, "sample")
    assert lo.dims == ("time", "state", "param") and lo.chunks is not None
    np.testing.assert_array_equal(lo.values, sampled_bounds(S)[0])
    np.testing.assert_array_equal(up.values, sampled_bounds(S)[1])
    np.testing.assert_array_equal(lo["time"].values, np.arange(7) * 0.1)


def test_entry_without_any_finite_sample_is_refused(S):
    S = S.copy()
    S[:, 2, 1, 3] = np.nan
    with pytest.raises(ValueError, match="no finite sample"):
        sampled_bounds(S)
    lo, up = sampled_bounds(da.from_array(S, chunks=(8, 7, 3, 4)))  # lazy: raised when computed
    with pytest.raises(ValueError, match="no finite sample"):
        lo.compute()
    with pytest.raises(TypeError, match=r"^axis: a dimension name \('sample'\) needs an xarray.DataArray"):
        sampled_bounds(S, "sample")


def test_bounds_widened_by_new_sensitivities_keep_the_old_where_these_are_nan():
    lo, up = np.zeros((2, 2)), np.ones((2, 2))
    new = np.array([[[-1.0, 0.5], [np.nan, 2.0]]])
    wl, wu = combine_bounds([(lo, up), sampled_bounds(new, check=False)])
    np.testing.assert_array_equal(wl, [[-1.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(wu, [[1.0, 1.0], [1.0, 2.0]])


def test_bounds_combined_part_by_part_equal_the_whole():
    rng = np.random.default_rng(8)
    S = rng.normal(size=(30, 5, 3, 2))
    S[:10, 0, 0, 0] = np.nan  # no finite sample in the first part at this entry: the others decide
    parts = [sampled_bounds(S[k:k + 10], 0, check=False) for k in range(0, 30, 10)]
    lower, upper = combine_bounds(parts)
    whole = sampled_bounds(S, 0)
    np.testing.assert_array_equal(lower, whole[0])
    np.testing.assert_array_equal(upper, whole[1])
    S[:, 1, 2, 1] = np.nan  # no finite sample anywhere: refused, as sampled_bounds refuses it
    with pytest.raises(ValueError, match="no finite sample"):
        combine_bounds(sampled_bounds(S[k:k + 10], 0, check=False) for k in range(0, 30, 10))
