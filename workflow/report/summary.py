"""The report's numbers, computed once from a store's groups with the engine's functions: nothing
here re-derives what ``sts_core`` computes.

- containment: :class:`sts_core.validation.ContainmentAccumulator` (with the run's tolerance; failed
  samples excluded and counted), chunk by chunk (:func:`containment_of`);
- claims: the description's ``claims`` callable (for the STS system :func:`sts_core.systems.sts.claims.headline_claims`)
  on the final bounds (:func:`claims_rows`);
- the compensation d of Proposition 1: :func:`sts_core.overapprox.vertex_parameters` (:func:`compensation`);
- trust, convergence and the sound bound: arranged from the records the pipeline stored.

:class:`ReportData` is what the figures (:mod:`workflow.report.figures`) draw; :func:`report_data` gathers
it from a mapping of groups or from :func:`workflow.api.open_results`'s DataTree.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import xarray as xr

from sts_core.description import SYMBOLS
from sts_core.overapprox import vertex_parameters
from sts_core.validation import ContainmentAccumulator

SYSTEM_DIMS = dict(SYMBOLS)


# ----------------------------------------------------------------------------------------------
# Groups and arrays


def to_jsonable(obj: Any) -> Any:
    """Plain JSON values: numpy scalars/arrays to Python, NaN/inf to None, objects via to_dict."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, xr.DataArray):
        return to_jsonable(obj.values)
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "to_dict") and callable(obj.to_dict):
        return to_jsonable(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    return str(obj)


def groups_of(source: Mapping[str, xr.Dataset] | xr.DataTree) -> dict[str, xr.Dataset]:
    """Group name → Dataset, from a mapping or a DataTree (one node per group, as ``open_results``)."""
    if isinstance(source, xr.DataTree):
        return {name: node.to_dataset() for name, node in source.children.items()}
    return dict(source)


def array(ds: xr.Dataset | None, name: str, dims: tuple[str, ...]) -> np.ndarray | None:
    """ds[name] as a float array in the given dimension order (None if absent)."""
    if ds is None or name not in ds:
        return None
    return np.asarray(ds[name].transpose(*dims).values, dtype=float)


def time_axis(groups: Mapping[str, xr.Dataset]) -> np.ndarray:
    for g in ("reference", "bounds", "validation", "falsified"):
        ds = groups.get(g)
        if ds is not None and "time" in ds.coords:
            return np.asarray(ds["time"].values, dtype=float)
    raise ValueError("report: no group has a 'time' coordinate")


def final_name(groups: Mapping[str, Any]) -> str:
    """The bounds the claims are read from: the refined ones when the refinement ran."""
    return "falsified" if "falsified" in groups else "bounds"


@dataclasses.dataclass
class ReportData:
    """What the figures draw, gathered once: time grid, nominal, bounds (sampled and falsified), the
    valid validation trajectories (failed ones removed, counted in ``n_failed``), and the groups."""

    t: np.ndarray
    nominal: dict[str, np.ndarray | None]           # sym -> (T, n)
    lower: dict[str, np.ndarray | None]
    upper: dict[str, np.ndarray | None]
    f_lower: dict[str, np.ndarray | None]           # falsified group
    f_upper: dict[str, np.ndarray | None]
    values: dict[str, np.ndarray | None]            # validation, valid samples only: (n, T, k)
    n_validation: int
    n_failed: int
    groups: dict[str, xr.Dataset] = dataclasses.field(default_factory=dict, repr=False)
    reference: dict[str, np.ndarray | None] = dataclasses.field(default_factory=dict)  # the model's own: sym -> (T, n)


def report_data(source: Mapping[str, xr.Dataset] | xr.DataTree | ReportData) -> ReportData:
    """:class:`ReportData` from the groups ("reference", "bounds", "validation", "falsified"), a
    DataTree of a store, or a ReportData (returned as is)."""
    if isinstance(source, ReportData):
        return source
    groups = groups_of(source)
    t = time_axis(groups)
    ref, bnd, fal, val = (groups.get(k) for k in ("reference", "bounds", "falsified", "validation"))
    nominal = {sym: array(ref, f"{sym}_hat", ("time", dim)) for sym, dim in SYMBOLS}
    reference = {sym: array(ref, f"{sym}_ref", ("time", dim)) for sym, dim in SYMBOLS}
    lower, upper, f_lower, f_upper, values = {}, {}, {}, {}, {}
    for sym, dim in SYMBOLS:
        lower[sym] = array(bnd, f"{sym}_lower", ("time", dim))
        upper[sym] = array(bnd, f"{sym}_upper", ("time", dim))
        f_lower[sym] = array(fal, f"{sym}_lower", ("time", dim))
        f_upper[sym] = array(fal, f"{sym}_upper", ("time", dim))
        values[sym] = array(val, sym, ("sample", "time", dim))
    n_validation = n_failed = 0
    present = [v for v in values.values() if v is not None]
    if present:
        n_validation = present[0].shape[0]
        ok = np.ones(n_validation, dtype=bool)
        for v in present:
            ok &= np.all(np.isfinite(v), axis=(1, 2))
        if val is not None and "status" in val:
            ok &= np.asarray(val["status"].values) == 0
        n_failed = int((~ok).sum())
        values = {k: (v[ok] if v is not None else None) for k, v in values.items()}
    return ReportData(t, nominal, lower, upper, f_lower, f_upper, values, n_validation, n_failed, groups, reference)


def final_bounds_rows(d: ReportData, comps: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The final over-approximation (the refined bounds when the refinement ran, eq. (20)-(21) else), one row a
    component in its display unit: the nominal value and the bounds at t_f, and the widest the bounds get."""
    rows = []
    for sym, _ in SYMBOLS:
        lower = d.f_lower[sym] if d.f_lower[sym] is not None else d.lower[sym]
        upper = d.f_upper[sym] if d.f_upper[sym] is not None else d.upper[sym]
        if lower is None or upper is None:
            continue
        nominal = d.nominal[sym]
        for k, name in enumerate(comps[sym].names):
            scale, unit = comps[sym].display(k)
            width = (upper[:, k] - lower[:, k]) * scale
            j = int(np.argmax(width))
            rows.append({"symbol": sym, "component": name, "unit": unit, "t_f": float(d.t[-1]),
                         "nominal_t_f": None if nominal is None else float(nominal[-1, k] * scale),
                         "lower_t_f": float(lower[-1, k] * scale), "upper_t_f": float(upper[-1, k] * scale),
                         "width_t_f": float(width[-1]), "width_max": float(width[j]), "t_width_max": float(d.t[j])})
    return rows


def drawn_indices(n: int, outside: np.ndarray, limit: int) -> np.ndarray:
    """At most ``limit`` of ``n`` trajectory indices: those in ``outside`` (leaving the bounds) first,
    then evenly spaced others."""
    if n <= limit:
        return np.arange(n)
    first = np.asarray(outside, dtype=int)[:limit]
    rest = np.setdiff1d(np.arange(n), first)
    k = limit - len(first)
    pick = rest[np.linspace(0, len(rest) - 1, k).round().astype(int)] if k > 0 else np.array([], dtype=int)
    return np.sort(np.concatenate([first, pick]))


def drawn_subset(V: np.ndarray, lo: np.ndarray | None, up: np.ndarray | None, max_drawn: int) -> np.ndarray:
    """Indices of the trajectories drawn: every one leaving the bounds first, then evenly spaced others."""
    outside = np.array([], dtype=int)
    if lo is not None and up is not None and V.shape[0] > max_drawn:
        outside = np.flatnonzero(np.any((V < lo) | (V > up), axis=(1, 2)))
    return drawn_indices(V.shape[0], outside, max_drawn)


# ----------------------------------------------------------------------------------------------
# Containment (the engine's)


def containment_of(values: xr.Dataset, bounds: xr.Dataset | dict[str, xr.Dataset], rtol: float = 0.0,
                   atol: float = 0.0) -> dict:
    """Fraction of (sample, time, component) points of each of x, y, u inside Proposition 1's bounds,
    by :class:`sts_core.validation.ContainmentAccumulator`, read chunk by chunk (memory: one chunk,
    whatever the number of samples), within the tolerance of :func:`sts_core.validation.tolerance`.
    Samples with a nonzero ``status`` (or a non-finite value) are failed: excluded and counted.
    ``bounds`` is one group or a mapping name → group; the result is keyed the same way, each with
    an ``outside_samples`` array of the samples leaving that group's bounds."""
    many = isinstance(bounds, dict)
    bounds = bounds if many else {"": bounds}
    syms = [s for s in SYSTEM_DIMS if s in values]
    acc = {(b, sym): ContainmentAccumulator(array(ds, f"{sym}_lower", ("time", SYSTEM_DIMS[sym])),
                                            array(ds, f"{sym}_upper", ("time", SYSTEM_DIMS[sym])), rtol=rtol,
                                            atol=atol, names=[str(v) for v in ds[SYSTEM_DIMS[sym]].values])
           for b, ds in bounds.items() for sym in syms}
    n = values.sizes["sample"]
    step = int(values.attrs.get("chunk_size", n) or n) or 1
    have_status = "status" in values
    for start in range(0, n, step):
        block = values.isel(sample=slice(start, start + step))[(["status"] if have_status else []) + syms].load()
        ok = block["status"].values == 0 if have_status else np.ones(block.sizes["sample"], dtype=bool)
        for sym in syms:
            V = block[sym].transpose("sample", "time", SYSTEM_DIMS[sym]).values.astype(float)
            V[~ok] = np.nan  # failed samples: excluded and counted
            for b in bounds:
                acc[b, sym].add(V, start)
    out = {}
    for b in bounds:
        out[b] = {sym: acc[b, sym].result().to_dict() for sym in syms}
        parts = [acc[b, s].outside_sample_indices() for s in syms]
        out[b]["outside_samples"] = np.unique(np.concatenate(parts)) if parts else np.array([], dtype=int)
    return out if many else out[""]


def containment_section(groups: Mapping[str, xr.Dataset], rtol: float = 0.0, atol: float = 0.0) -> dict[str, Any]:
    """summary.json's ``containment``: the validation set (and the box corners) in the sampled bounds."""
    out: dict[str, Any] = {}
    bounds = groups.get("bounds")
    if bounds is None:
        return out
    if groups.get("validation") is not None:
        c = containment_of(groups["validation"], bounds, rtol, atol)
        c.pop("outside_samples")
        out.update(c)
        if c:
            out["n_failed_samples"] = max(v["n_failed"] for v in c.values())
    if groups.get("corners") is not None:
        c = containment_of(groups["corners"], bounds, rtol, atol)
        c.pop("outside_samples")
        out["corners"] = c
    return out


# ----------------------------------------------------------------------------------------------
# Claims (the description's)


def claims_rows(claims: Callable[..., list] | None, groups: Mapping[str, xr.Dataset],
                containment: Mapping[str, Any] | None = None, confirmed: bool | None = None) -> list[dict[str, Any]]:
    """The description's claims on the final bounds (``falsified`` when present, else ``bounds``),
    as dicts with the bounds they were read from. ``containment``: x/y/u → the containment of the
    validation set in those bounds (a ``Containment.to_dict()``). ``confirmed`` False (the refinement
    did not confirm the bounds): a row that holds says "not confirmed" instead."""
    if claims is None:
        return []
    name = final_name(groups)
    final, ref = groups[name], groups["reference"]
    reference = {f"{s}_hat": array(ref, f"{s}_hat", ("time", d)) for s, d in SYMBOLS}
    bounds = [array(final, f"{s}_{side}", ("time", d)) for s, d in SYMBOLS for side in ("lower", "upper")]
    rows = [c.to_dict() for c in claims(time_axis(groups), *bounds, reference, containment=containment)]
    for r in rows:
        r["bounds"] = name
        if r["holds"] and confirmed is False:
            r["holds"] = "not confirmed"
    return rows


# ----------------------------------------------------------------------------------------------
# Proposition 1's compensation d (the engine's)


def compensation(groups: Mapping[str, xr.Dataset], output: int, group: str = "bounds") -> dict[str, np.ndarray] | None:
    """For output ``output``: the compensation Σ_j dⁱ_j(π̲ⁱ_j − π̄ⁱ_j) (T,) of Proposition 1, dⁱ (T, n_p)
    and π̲ⁱ (T, n_p), from :func:`sts_core.overapprox.vertex_parameters` on the group's S^y bounds;
    None when the S^y bounds or the box are absent."""
    ds, ref = groups.get(group), groups.get("reference")
    S_lo = array(ds, "S_y_lower", ("time", "output", "param"))
    S_up = array(ds, "S_y_upper", ("time", "output", "param"))
    p_lo, p_up = array(ref, "p_lower", ("param",)), array(ref, "p_upper", ("param",))
    if S_lo is None or S_up is None or p_lo is None or p_up is None:
        return None
    pi_lower, pi_upper, d = vertex_parameters(S_lo[:, output:output + 1], S_up[:, output:output + 1], p_lo, p_up)
    pi_lower, pi_upper, d = pi_lower[:, 0], pi_upper[:, 0], d[:, 0]
    return {"correction": np.einsum("tj,tj->t", d, pi_lower - pi_upper), "d": d, "pi_lower": pi_lower}


def dzeta_window(t: np.ndarray, comp: Mapping[str, np.ndarray] | None, window) -> tuple[float, float]:
    """(t0, t1) of the zoom: as given, or "auto" (around the first time the compensation switches on)."""
    if window != "auto":
        return float(window[0]), float(window[1])
    if comp is not None:
        corr = comp["correction"]
        on = np.flatnonzero(corr > 0.01 * corr.max()) if corr.max() > 0 else []
        if len(on):
            tc = t[on[0]]
            return max(t[0], tc - 0.07), min(t[-1], tc + 0.08)
    return 0.55, 0.70


def d_switches(t: np.ndarray, comp: Mapping[str, np.ndarray], window: tuple[float, float],
               names) -> list[dict[str, Any]]:
    """Times in the window where a dⁱ_j switches on (0 → bound), off (bound → 0), or from one bound
    to the other (π̲ⁱ_j flips while d ≠ 0 on either side)."""
    t0, t1 = window
    d, pi = comp["d"], comp["pi_lower"]
    nz = d != 0.0
    out = []
    for k in range(1, len(t)):
        if not (t0 - 1e-9 <= t[k] <= t1 + 1e-9):
            continue
        on = [names[j] for j in np.flatnonzero(nz[k] & ~nz[k - 1])]
        off = [names[j] for j in np.flatnonzero(~nz[k] & nz[k - 1])]
        flip = [names[j] for j in np.flatnonzero(nz[k] & nz[k - 1] & (pi[k] != pi[k - 1]))]
        if on or off or flip:
            out.append({"t": round(float(t[k]), 9), "on": on, "off": off, "other_bound": flip})
    return out


# ----------------------------------------------------------------------------------------------
# Falsification


def falsification_rounds(falsification: Any, t: np.ndarray) -> list[dict[str, Any]]:
    """Normalise what the caller gives into rounds {t, time_per_step (T,) or scalar, J_F (T,)}.

    Accepted: a :class:`sts_core.falsification.Falsification` (``.rounds``), a dict with ``rounds``
    (each with ``J_F_t``/``J_F`` and ``time_per_time_step``/``time``), or a flat dict with ``J_F``
    (or ``J_F_t``) and ``time_per_time_step`` (scalar or per-time array), optionally ``time_grid``/``t``.
    """
    if falsification is None:
        return []

    def one(r: Any) -> dict[str, Any] | None:
        get = (lambda k: r.get(k)) if isinstance(r, Mapping) else (lambda k: getattr(r, k, None))
        J = next((get(k) for k in ("J_F_t", "J_F", "cost") if get(k) is not None), None)
        if J is None:
            return None
        J = np.asarray(J, dtype=float).ravel()
        tt = next((get(k) for k in ("time_grid", "t", "times") if get(k) is not None), None)
        tt = np.asarray(tt, dtype=float).ravel() if tt is not None else t[: len(J)]
        per = get("time_per_time_step")
        if per is None and get("time") is not None and np.ndim(get("time")) == 0:
            per = float(get("time")) / max(len(J), 1)
        if per is not None:
            per = np.asarray(per, dtype=float)
        return {"t": tt, "J_F": J, "time_per_step": per, "total": get("time"), "index": get("index")}

    rounds = getattr(falsification, "rounds", None)
    if rounds is None and isinstance(falsification, Mapping):
        rounds = falsification.get("rounds")
    out = []
    if rounds:
        out = [o for o in (one(r) for r in rounds) if o is not None]
    if not out:
        o = one(falsification)
        if o is not None:
            out = [o]
    return out


def falsification_summary(falsification: Any, rounds: list[dict[str, Any]]) -> dict[str, Any]:
    if not rounds:
        return {"ran": False}
    out: dict[str, Any] = {"ran": True, "n_rounds": len(rounds),
                           "J_F_min": [float(np.nanmin(r["J_F"])) if np.isfinite(r["J_F"]).any() else None
                                       for r in rounds]}
    if isinstance(falsification, Mapping):
        out["details"] = to_jsonable({k: v for k, v in falsification.items()
                                      if isinstance(v, (bool, int, float, str, np.generic))})
    elif hasattr(falsification, "to_dict"):
        out["details"] = to_jsonable(falsification.to_dict())
    return out


# ----------------------------------------------------------------------------------------------
# Trust, convergence, the sound bound (from the records the pipeline stored)


def trust_summary(record: dict | None, n_known: dict[str, int], holdout: dict | None = None) -> dict[str, Any]:
    """The trust section of summary.json from the ``falsified`` group's record (None: no refinement ran;
    ``holdout`` is then the holdout bound against the sampled bounds, if P_s was simulated)."""
    if record is None:
        return {"refined": False, "confirmed": False, "known_trajectories": n_known, "holdout": holdout,
                "reason": "the refinement (falsification) did not run: sampled bounds are not guaranteed bounds"}
    rounds = record["rounds"]
    return {
        "refined": True, "confirmed": bool(record["converged"]), "rounds": len(rounds),
        "max_rounds": record["max_rounds"], "time_s": record["time"], "known_trajectories": n_known,
        "n_evidence": record["n_evidence"], "n_widened_entries": record["n_widened_entries"],
        "n_entries": record["n_entries"], "holdout_fed": record["holdout_fed"],
        "remaining": {k: v["n_witnesses"] for k, v in record["remaining"].items()},
        "holdout": record["holdout"], "tolerance": {"rtol": record["rtol"], "atol": record["atol"]},
        "per_round": [{k: r[k] for k in ("index", "phase", "time", "n_witnesses", "n_segment_points",
                                         "n_search_points", "n_widened", "n_vertices")}
                      | {"witnesses": {s: f["n_witnesses"] for s, f in r["found"].items()}} for r in rounds],
    }


def widening(sampled: xr.Dataset, final: xr.Dataset) -> dict[str, float]:
    """How much wider the final over-approximation is than the sampled one: per system, the median over
    components of the ratio of their mean widths over time."""
    out = {}
    for sym, _ in SYMBOLS:
        w0 = (sampled[f"{sym}_upper"] - sampled[f"{sym}_lower"]).values.mean(axis=0)
        w1 = (final[f"{sym}_upper"] - final[f"{sym}_lower"]).values.mean(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            out[sym] = float(np.nanmedian(w1 / w0))
    return out


def verdict_lines(trust: dict[str, Any]) -> list[str]:
    """The first lines of summary.md: whether the bounds are confirmed, and the probability of leaving."""
    known = trust.get("known_trajectories", {})
    what = ", ".join(f"{name} {n}" for name, n in known.items())
    if not trust["refined"]:
        lines = [f"**Bounds NOT confirmed**: {trust['reason']}."]
    elif trust["confirmed"]:
        lines = [f"**Bounds confirmed against every known trajectory**: no trajectory the run simulated ({what}, and "
                 f"{trust['n_evidence']} refinement points) leaves the final over-approximation, after "
                 f"{trust['rounds']} refinement round(s). This is evidence, not proof: the bounds remain sampled."]
    else:
        rem = ", ".join(f"{k} {v}" for k, v in trust["remaining"].items())
        what = (f"with known trajectories still outside the final over-approximation ({rem})" if rem else
                "before a falsification search ran")
        lines = [f"**Bounds NOT confirmed: the refinement budget ran out** ({trust['rounds']} of {trust['max_rounds']} "
                 f"rounds) {what}. The claims below are not established; raise `falsification.max_rounds` or the "
                 "sample count."]
    h = trust.get("holdout")
    if h and h["M"]:
        judged = "the bounds they were held out from" if trust["refined"] else "the sampled bounds"
        lines.append(
            f"**Probability of leaving**: of M = {h['M']} i.i.d. uniform validation trajectories (P_s), "
            f"k = {h['any']['k']} leave {judged} (a failed integration counts as leaving), so a new trajectory from the box leaves "
            f"them with probability ≤ ε = {h['any']['epsilon']:.4g}, with confidence 1 − β (β = {h['beta']:g}); "
            + ", ".join(f"{s}: k = {h[s]['k']}, ε = {h[s]['epsilon']:.4g}" for s in ("x", "y", "u")) + ".")
    return lines


def refinement_verdict(store_path: str | Path) -> tuple[bool | None, str]:
    """(confirmed, one line) from a store's ``falsified`` group; None when no refinement ran."""
    path = Path(store_path)
    if not (path / "falsified" / "zarr.json").exists():
        return None, "bounds not confirmed: the refinement (falsification) did not run"
    rec = json.loads(xr.open_zarr(path, group="falsified", consolidated=False).attrs["record"])
    against = contradictions(path)
    if rec["converged"] and not against:
        return True, (f"bounds confirmed: no known trajectory leaves the final over-approximation "
                      f"({len(rec['rounds'])} refinement round(s))")
    why = []
    if not rec["converged"]:  # the budget first: it is what the user can raise
        left = ", ".join(f"{k} {v['n_witnesses']}" for k, v in rec["remaining"].items())
        what = (f"with known trajectories outside the bounds ({left})" if left else
                "before a falsification search ran")
        why.append(f"the refinement budget ran out after {len(rec['rounds'])} round(s) {what}; raise "
                   "falsification.max_rounds")
    if against:
        why.append(f"{len(against)} trajectory(ies) of the requirements' counterexample searches leave the final "
                   f"over-approximation (e.g. {against[0]['component']} at t = {against[0]['t']:g} s, by "
                   f"{against[0]['excess']:.3g})")
    return False, "bounds NOT confirmed: " + "; and ".join(why)


# ----------------------------------------------------------------------------------------------
# Requirements (the requirements group's)


def requirements_rows(source: str | Path | xr.Dataset) -> list[dict[str, Any]]:
    """One row per requirement from a store's ``requirements`` group (or the group itself): its name, the
    requirement in one line, the verdict and why, the margins in its unit, where it is decided, the holdout
    ε_req, the counterexample's parameters and source, the search's simulations."""
    ds = source if isinstance(source, xr.Dataset) else open_requirements(source)
    if ds is None:
        return []
    specs = {r["name"]: r for r in json.loads(ds.attrs.get("requirements", "[]"))}
    params = [str(p) for p in ds["param"].values]
    rows = []
    for k, name in enumerate(str(n) for n in ds["requirement"].values):
        one = ds.isel(requirement=k)
        cex = one["counterexample_p"].values
        rows.append({
            "name": name, "text": str(one["text"].values), "verdict": str(one["verdict"].values),
            "reason": str(one["reason"].values), "unit": str(one["unit"].values),
            "margin_lower": float(one["margin_lower"]), "margin_upper": float(one["margin_upper"]),
            "time": float(one["time"]), "k_validation": int(one["k_validation"]), "M": int(ds.attrs.get("M", 0)),
            "epsilon": float(one["epsilon"]), "simulations": int(one["simulations"]),
            "nearest_source": str(one["nearest_source"].values),
            "counterexample": dict(zip(params, cex.tolist())) if np.all(np.isfinite(cex)) else None,
            "counterexample_value": float(one["counterexample_value"]),
            "signal": str(one["signal"].values), "symbol": specs.get(name, {}).get("symbol"),
            "note": specs.get(name, {}).get("spec", {}).get("note", ""), "source": specs.get(name, {}).get("source"),
        })
    return rows


def contradictions(path: str | Path) -> list[dict[str, Any]]:
    """The trajectories the requirements' searches found outside the final bounds (their own data contradicting
    them): requirement, p, t, component, excess; [] when none."""
    path = Path(path)
    if not (path / "requirements" / "zarr.json").exists():
        return []
    return json.loads(xr.open_zarr(path, group="requirements", consolidated=False).attrs.get("contradicted", "[]"))


def open_requirements(path: str | Path) -> xr.Dataset | None:
    """The store's ``requirements`` group, loaded (None when the run answered none)."""
    path = Path(path)
    if not (path / "requirements" / "zarr.json").exists():
        return None
    return xr.open_zarr(path, group="requirements", consolidated=False, chunks=None).load()


def requirements_verdict(store_path: str | Path) -> tuple[dict[str, int], str]:
    """(count per verdict, one line naming the violated and undecided requirements) of a store; ({}, "") when
    it answers none."""
    rows = requirements_rows(store_path)
    if not rows:
        return {}, ""
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("holds", "violated", "undecided")}
    named = [f"{r['name']!r} {r['verdict']}"
             + (f" by {-r['margin_upper']:.4g}{'' if r['unit'] == '1' else ' ' + r['unit']} at t = {r['time']:g} s"
                if r["verdict"] == "violated" else "")
             for r in rows if r["verdict"] != "holds"]
    return counts, (f"requirements: {counts['holds']} hold, {counts['violated']} violated, {counts['undecided']} "
                    "undecided" + (f" ({'; '.join(named)})" if named else ""))


def guaranteed_summary(g: xr.Dataset) -> dict[str, Any]:
    """The sound bound beside the sampled one: up to when it is finite, its width ratio at a few times."""
    t = g["time"].values
    ratio = g["width_ratio"].values
    at = {}
    for tq in (0.01, 0.02, 0.05, 0.1, 0.5, 1.0, float(t[-1])):
        if t[0] < tq <= t[-1]:
            k = int(np.argmin(np.abs(t - tq)))
            at[f"{t[k]:g}"] = float(ratio[k]) if np.isfinite(ratio[k]) else None
    return {"finite_until_s": float(g.attrs["finite_until"]), "elapsed_s": float(g.attrs["elapsed"]),
            "n_steps": int(g.attrs["n_steps"]), "message": str(g.attrs["message"]), "width_ratio_at": at}


def convergence_summary(conv: xr.Dataset) -> dict[str, Any]:
    """Per N: each system's mean width over time relative to the largest N (median over components),
    and the fraction of box corners leaving each over-approximation."""
    N = [int(n) for n in conv["n_samples"].values]
    n_corners = int(conv.attrs.get("n_corners", 0))
    rows = []
    for k, n in enumerate(N):
        row: dict[str, Any] = {"N": n}
        for sym, _ in SYMBOLS:
            width = (conv[f"{sym}_upper"] - conv[f"{sym}_lower"]).values.mean(axis=1)  # (N, component)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = width[k] / width[-1]
            row[f"width_{sym}"] = float(np.nanmedian(ratio))
        if n_corners:
            for sym in ("x", "y", "u", "any"):
                row[f"corners_leaving_{sym}"] = float(conv[f"corners_leaving_{sym}"].values[k]) / n_corners
        rows.append(row)
    return {"rows": rows, "n_corners": n_corners}
