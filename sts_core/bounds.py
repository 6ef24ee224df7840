"""Sampled sensitivity bounds (`eq:SamplingApproach`), and those of a union of sample sets (the
falsification widens the bounds with each set it finds).

    S̄_ij(t) = max_{p ∈ P} S_ij(t; p),   S̲_ij(t) = min_{p ∈ P} S_ij(t; p)

over the sample axis of an array of sensitivities, e.g. S_x (n, T, n_x, n_p) → (T, n_x, n_p).

A sample whose integration failed is a NaN row (:func:`sts_core.sensitivity.integrate` leaves the
outputs it never reached NaN); the reductions are NaN-aware, so failed samples drop out of the min and
max. They are *not* silently forgotten: count them from the integrator's ``status`` (the bounds of an
entry with no finite sample at all are refused).

The same function works on NumPy arrays, Dask arrays and xarray DataArrays without importing Dask:
``np.nanmin``/``np.nanmax`` dispatch to ``dask.array.nanmin``/``nanmax`` through NumPy's
``__array_function__`` protocol (the result stays lazy), and a DataArray is reduced with its own
``.min(..., skipna=True)`` (which keeps its coordinates and its laziness when Dask-backed). For a lazy
result the finiteness check is attached to the graph (``map_blocks``) and raises when computed.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np


def _check_finite_block(block: np.ndarray, *, which: str) -> np.ndarray:
    bad = ~np.isfinite(block)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"sampled_bounds: {int(bad.sum())} {which} bound entr{'y has' if bad.sum() == 1 else 'ies have'} "
            f"no finite sample (every sample NaN/failed there, or an infinite sensitivity); first at index "
            f"{first} of its block"
        )
    return block


def _checked(bound: Any, which: str) -> Any:
    """Raise ValueError now (eager) or at compute time (lazy) if ``bound`` has a non-finite entry."""
    if hasattr(bound, "variable") and hasattr(bound, "dims"):  # xarray.DataArray
        return bound.copy(data=_checked(bound.data, which))
    if isinstance(bound, np.ndarray) or np.isscalar(bound):
        _check_finite_block(np.asarray(bound), which=which)
        return bound
    if hasattr(bound, "map_blocks"):  # dask.array.Array (duck-typed: no dask import here)
        return bound.map_blocks(_check_finite_block, which=which, dtype=bound.dtype)
    return _checked(np.asarray(bound), which)


def sampled_bounds(S: Any, axis: int | str = 0, *, check: bool = True) -> tuple[Any, Any]:
    """(S̲, S̄): NaN-aware min and max of ``S`` over the sample ``axis`` (`eq:SamplingApproach`).

    ``S`` is a NumPy array, a Dask array (result lazy) or an xarray DataArray (``axis`` may then be a
    dimension name, e.g. ``"sample"``). Raises ValueError (at compute time for lazy input) if an entry
    of the bounds has no finite sample. Returns arrays of the type of ``S``.
    """
    # NaN (a failed sample) is skipped with fmin/fmax, which warn about nothing: warnings.catch_warnings
    # is process-wide state, not safe while several designs' phases run in threads
    if hasattr(S, "variable") and hasattr(S, "dims"):  # xarray.DataArray
        kw = {"dim": axis} if isinstance(axis, str) else {"axis": axis}
        if S.chunks is None:
            lower, upper = S.reduce(np.fmin.reduce, **kw), S.reduce(np.fmax.reduce, **kw)
        else:  # lazy: reduced on the workers, where an all-NaN slice's warning is harmless (refused below)
            lower, upper = S.min(skipna=True, **kw), S.max(skipna=True, **kw)
    else:
        if isinstance(axis, str):
            raise TypeError(f"axis: a dimension name ({axis!r}) needs an xarray.DataArray, got {type(S).__name__}")
        if not hasattr(S, "__array_function__"):
            S = np.asarray(S, dtype=float)
        if isinstance(S, np.ndarray):
            lower, upper = np.fmin.reduce(S, axis=axis), np.fmax.reduce(S, axis=axis)
        else:  # a dask array
            lower, upper = np.nanmin(S, axis=axis), np.nanmax(S, axis=axis)
    if check:
        lower, upper = _checked(lower, "lower"), _checked(upper, "upper")
    return lower, upper


def combine_bounds(parts: Iterable[tuple[np.ndarray, np.ndarray]], *, check: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The sampled bounds of a union of sample sets from the bounds of each (elementwise fmin/fmax:
    an entry with no finite sample in one part takes the others'), so that `eq:SamplingApproach` over
    many samples can be computed part by part. ``check`` as in :func:`sampled_bounds`, on the union."""
    lower = upper = None
    for lo, up in parts:
        lo, up = np.asarray(lo, dtype=float), np.asarray(up, dtype=float)
        lower = lo if lower is None else np.fmin(lower, lo)
        upper = up if upper is None else np.fmax(upper, up)
    if lower is None:
        raise ValueError("combine_bounds: no parts")
    if check:
        _check_finite_block(lower, which="lower"), _check_finite_block(upper, which="upper")
    return lower, upper
