"""Which parameter matters, and when: the store's ``sensitivity`` group.

It is reduced from the sums each chunk of P_b stores with its sensitivities
(:func:`workflow.run.tasks.chunk_summaries`), ``BOUNDS_WINDOW`` chunks at a time and added in chunk order,
so that it reads kilobytes per chunk, never a sensitivity, and gives the same bits however the run went;
the formulas are :mod:`sts_core.global_sensitivity`'s. :func:`dominant` and :func:`claim_drivers` read
the group for the report.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from sts_core import global_sensitivity as gs
from sts_core.description import SYMBOLS, ProblemDescription
from storage.store import Store, make_dataset, open_group

from ..config import RunConfig

BOUNDS_WINDOW = 16  # chunks of stored sums read at a time (1 MB a chunk for the STS model)


def stored_moments(config: RunConfig, store: Store) -> dict[str, gs.Moments]:
    """x, y, u → the :class:`~sts_core.global_sensitivity.Moments` of P_b's successful samples, from the sums
    its chunks stored, added chunk after chunk (:func:`~sts_core.global_sensitivity.combine_moments`: the
    same bits whatever the window), BOUNDS_WINDOW chunks read at a time."""
    store.require_complete("samples")
    size = int(store.group_attrs("samples")["chunk_size"])
    n_chunks = int(store.group_attrs("samples")["n_chunks"])
    total: dict[str, gs.Moments] = {}
    for first in range(0, n_chunks, BOUNDS_WINDOW):
        rows = slice(first, min(first + BOUNDS_WINDOW, n_chunks))
        status = store.read_region("samples", "status", slice(rows.start * size, rows.stop * size))
        q = store.read_region("samples", "p", slice(rows.start * size, rows.stop * size)) - config.box.nominal
        read = {sym: [store.read_region("samples", name.format(sym), rows) for name in
                      ("{}_chunk_moments", "S_{}_chunk_moments", "S_{}_chunk_gram")] for sym, _ in SYMBOLS}
        for k in range(rows.stop - rows.start):
            ok = status[k * size:(k + 1) * size] == 0
            qk = q[k * size:(k + 1) * size][ok]
            for sym, (v, vp, gram) in read.items():
                m = gs.Moments(n=int(ok.sum()), **{f: v[k, j] for j, f in enumerate(gs.VALUE_MOMENTS.values())},
                               **{f: vp[k, j] for j, f in enumerate(gs.CROSS_MOMENTS.values())}, gram=gram[k],
                               q_sum=qk.sum(axis=0), q_sumsq=(qk * qk).sum(axis=0))
                total[sym] = m if sym not in total else gs.combine_moments([total[sym], m])
    return total


def sensitivity_dataset(config: RunConfig, moments: dict[str, gs.Moments], S_lower: np.ndarray, S_upper: np.ndarray,
                        bounds_from: str) -> xr.Dataset:
    """The ``sensitivity`` group from P_b's moments of x, y and u and the final sensitivity bounds [S̲; S̄]
    (T, n_v, n_p) of x, y and u stacked (those of ``bounds_from``)."""
    d: ProblemDescription = config.description
    box, width = d.box, d.box.width
    terms = gs.width_terms(S_lower, S_upper, box.lower, box.upper)
    threshold = float(config["sensitivity"]["collinearity_threshold"])
    names = d.parameters.names
    data: dict[str, np.ndarray] = {}
    sets: dict[str, list] = {}
    for sym, sl in d.slices.items():
        m = moments[sym]
        D, nu = gs.variance(m), gs.dgsm(m)
        C = gs.scaled_gram(m.gram, m.n * m.n_times, gs.scales(D), width)
        values, vectors = gs.active_subspace(C)
        largest, found = gs.minimal_collinear_sets(C, threshold, gs.set_sizes(len(names)))
        data.update({f"dgsm_{sym}": nu, f"total_upper_{sym}": gs.total_upper(nu, D, width),
                     f"first_lower_{sym}": gs.first_lower(m), f"width_share_{sym}": gs.width_shares(terms[:, sl]),
                     f"width_bound_{sym}": terms[:, sl].sum(axis=-1), f"variance_{sym}": D,
                     f"active_matrix_{sym}": C, f"eigenvalues_{sym}": values, f"eigenvectors_{sym}": vectors,
                     f"collinearity_{sym}": gs.collinearity(C), f"collinearity_by_size_{sym}": largest})
        sets[sym] = [{"params": [names[j] for j in s], "collinearity": _finite(g)} for s, g in found]
    ds = make_dataset(config.schema, "sensitivity", data, d.t_eval)
    ds.attrs.update({
        "n_samples": moments["x"].n, "bounds_from": bounds_from, "collinearity_threshold": threshold,
        "variance": "population variance (divided by n) over the successful samples of P_b, as SALib's dgsm",
        "collinear_sets": json.dumps(sets),
    })
    return ds


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def sensitivity_phase(config: RunConfig, store: Store, record, log) -> None:
    """The ``sensitivity`` group of a run: P_b's moments, and the final sensitivity bounds for the shares
    of the width."""
    start = time.perf_counter()
    m = stored_moments(config, store)
    bounds_from = store.final_group()
    S_lower, S_upper = (np.concatenate([store.read_region(bounds_from, f"S_{sym}_{side}", slice(None))
                                        for sym, _ in SYMBOLS], axis=1) for side in ("lower", "upper"))
    store.write_group("sensitivity", sensitivity_dataset(config, m, S_lower, S_upper, bounds_from),
                      attrs=record.phase("sensitivity analysis", start))
    log(f"sensitivity analysis: {m['x'].n} samples of P_b; the width shares from the group {bounds_from!r}")


def sensitivity(store: str | Path) -> xr.Dataset:
    """The ``sensitivity`` group of a finished store, loaded: DGSM, the bounds of the total and first-order
    Sobol indices, the width shares (time, component, param) for x, y and u, and the active subspace and
    collinearity over the whole motion (see ``storage/schema.py``)."""
    path = Path(store)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    ds = open_group(path, "sensitivity")
    if ds is None:
        if (path / "designs").is_dir():
            raise KeyError(f"{path} is a comparison store: each design's analysis is in designs/<key>; "
                           "open that one")
        raise KeyError(f"{path}: no sensitivity group (the run has not finished, or ran with "
                       "sensitivity.enabled = false); run `sts-reach run` to compute it")
    return ds.load()


# ----------------------------------------------------------------------------------------------
# What the report reads


def dominant(ds: xr.Dataset, sym: str, component: str, t: float, k: int = 3) -> list[dict[str, Any]]:
    """The ``k`` parameters with the largest share of the width of ``sym``'s ``component`` at the time of the
    grid nearest ``t``, each with its share, its DGSM bound on the total index and its correlation bound on
    the first-order index."""
    dim = dict(SYMBOLS)[sym]
    at = {dim: component}
    here = ds.sel(at).sel(time=t, method="nearest")
    share = here[f"width_share_{sym}"].values
    order = np.argsort(-np.nan_to_num(share, nan=-1.0), kind="stable")[:k]
    names = [str(n) for n in ds["param"].values]
    return [{"param": names[j], "width_share": _finite(share[j]),
             "total_upper": _finite(here[f"total_upper_{sym}"].values[j]),
             "first_lower": _finite(here[f"first_lower_{sym}"].values[j])} for j in order]


def claim_drivers(ds: xr.Dataset, claims: list[dict]) -> list[dict[str, Any]]:
    """For each claim row that names where it is read (``symbol``, ``component``, ``t``), its dominant
    parameters (:func:`dominant`)."""
    out = []
    for row in claims:
        if row.get("symbol") and row.get("component") and row.get("t") is not None:
            out.append({"claim": row["claim"], "symbol": row["symbol"], "component": row["component"],
                        "t": float(row["t"]), "parameters": dominant(ds, row["symbol"], row["component"], row["t"])})
    return out


def phases(ds: xr.Dataset, sym: str, n_phases: int = 4) -> list[dict[str, Any]]:
    """For each component of ``sym`` and each of ``n_phases`` equal parts of the motion (t0 excluded, where
    nothing may vary), the parameter of the largest mean DGSM bound on the total index."""
    dim = dict(SYMBOLS)[sym]
    t = ds["time"].values
    edges = np.linspace(t[0], t[-1], n_phases + 1)
    names = [str(n) for n in ds["param"].values]
    rows = []
    for c in ds[dim].values:
        T_up = ds[f"total_upper_{sym}"].sel({dim: c}).transpose("time", "param").values
        row = {"component": str(c), "phases": []}
        for a, b in zip(edges[:-1], edges[1:]):
            sel = (t > a) & (t <= b)
            mean = np.nanmean(np.where(np.isfinite(T_up[sel]), T_up[sel], np.nan), axis=0) if sel.any() else None
            if mean is None or not np.isfinite(mean).any():
                row["phases"].append({"t": [float(a), float(b)], "param": None, "total_upper": None})
            else:
                j = int(np.nanargmax(mean))
                row["phases"].append({"t": [float(a), float(b)], "param": names[j], "total_upper": float(mean[j])})
        rows.append(row)
    return rows


def summary(ds: xr.Dataset, claims: list[dict] | None = None) -> dict[str, Any]:
    """summary.json's ``sensitivity`` section: for every component at t_f its three largest DGSM bounds; each
    claim's dominant parameters; the dominant parameter by phase; the active subspace's spectrum and the
    pairs of parameters the motion cannot tell apart."""
    names = [str(n) for n in ds["param"].values]
    t_f = float(ds["time"].values[-1])
    out: dict[str, Any] = {"n_samples": int(ds.attrs["n_samples"]), "bounds_from": ds.attrs["bounds_from"],
                           "collinearity_threshold": float(ds.attrs["collinearity_threshold"]),
                           "collinear_sets": json.loads(ds.attrs["collinear_sets"]),
                           "at_tf": {}, "phases": {}, "active_subspace": {}}
    for sym, dim in SYMBOLS:
        at = ds[f"total_upper_{sym}"].isel(time=-1).transpose(dim, "param")
        first = ds[f"first_lower_{sym}"].isel(time=-1).transpose(dim, "param").values
        out["at_tf"][sym] = {}
        for i, c in enumerate(ds[dim].values):
            row = at.values[i]
            order = np.argsort(-np.nan_to_num(row, nan=-1.0), kind="stable")[:3]
            out["at_tf"][sym][str(c)] = [{"param": names[j], "total_upper": _finite(row[j]),
                                          "first_lower": _finite(first[i, j])} for j in order]
        out["phases"][sym] = phases(ds, sym)
        values = ds[f"eigenvalues_{sym}"].values
        vectors = ds[f"eigenvectors_{sym}"].transpose("param", "mode").values
        lead = np.argsort(-np.abs(vectors[:, 0]), kind="stable")[:3]
        total = values.sum()
        out["active_subspace"][sym] = {
            "eigenvalues": values.tolist(),
            "share_first": float(values[0] / total) if total > 0 else None,
            "first_vector": [{"param": names[j], "weight": float(vectors[j, 0])} for j in lead],
            "importance": dict(zip(names, np.sqrt(np.diag(ds[f"active_matrix_{sym}"].values)).tolist())),
            "collinearity_by_size": dict(zip((int(k) for k in ds["set_size"].values),
                                             (_finite(g) for g in ds[f"collinearity_by_size_{sym}"].values)))}
    out["t_f"] = t_f
    if claims:
        out["claims"] = claim_drivers(ds, claims)
    return out
