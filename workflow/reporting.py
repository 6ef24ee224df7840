"""``sts-reach report``: read a finished store, check containment, build the claims, write the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from sts_core.claims import headline_claims
from sts_core.validation import ContainmentAccumulator

from .report import drawn_indices, write_report

SYSTEM_DIMS = {"x": "state", "y": "output", "u": "input"}


def _open(path: Path, group: str) -> xr.Dataset | None:
    if not (path / group / "zarr.json").exists():
        return None
    return xr.open_zarr(path, group=group, consolidated=False)


def containment_of(values: xr.Dataset, bounds: xr.Dataset | dict[str, xr.Dataset]) -> dict:
    """Fraction of (sample, time, component) points of each of x, y, u inside Proposition 1's bounds,
    read chunk by chunk (memory: one chunk, whatever the number of samples). ``bounds`` is one group or
    a mapping name → group; the result is keyed the same way, each with an
    ``outside_samples`` array of the samples leaving that group's bounds."""
    many = isinstance(bounds, dict)
    bounds = bounds if many else {"": bounds}
    acc = {(b, sym): ContainmentAccumulator(ds[f"{sym}_lower"].values, ds[f"{sym}_upper"].values,
                                            names=list(ds[dim].values))
           for b, ds in bounds.items() for sym, dim in SYSTEM_DIMS.items()}
    n = values.sizes["sample"]
    step = int(values.attrs.get("chunk_size", n)) or n
    for start in range(0, n, step):
        block = values.isel(sample=slice(start, start + step))[["status", *SYSTEM_DIMS]].load()
        ok = block["status"].values == 0
        for sym in SYSTEM_DIMS:
            V = block[sym].values.copy()
            V[~ok] = np.nan  # failed samples: excluded and counted
            for b in bounds:
                acc[b, sym].add(V, start)
    out = {}
    for b in bounds:
        out[b] = {sym: acc[b, sym].result().to_dict() for sym in SYSTEM_DIMS}
        out[b]["outside_samples"] = np.unique(np.concatenate([acc[b, s].outside_sample_indices() for s in SYSTEM_DIMS]))
    return out if many else out[""]


def report_from_store(store_path: str | Path, out_dir: Path, max_figure_samples: int = 2000) -> list[Path]:
    """The report of a finished store. Containment reads the validation and corner groups chunk by
    chunk; the figures load at most ``max_figure_samples`` validation trajectories (every one leaving
    the bounds first), so memory does not grow with the number of samples."""
    path = Path(store_path)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    lazy = {g: ds for g in ("reference", "bounds", "validation", "corners", "falsified")
            if (ds := _open(path, g)) is not None}
    if "bounds" not in lazy:
        raise FileNotFoundError(f"{path}: the analysis has not finished (no bounds group); run `sts-reach run`")
    groups = {g: lazy[g].load() for g in ("reference", "bounds", "falsified") if g in lazy}
    ref, bounds = groups["reference"], groups["bounds"]
    targets = {k: groups[k] for k in ("bounds", "falsified") if k in groups}
    contained = extra_val = None
    extra: dict = {}
    if "validation" in lazy:
        c = containment_of(lazy["validation"], targets)
        outside = c["bounds"].pop("outside_samples")
        contained = c["bounds"]
        if "falsified" in c:
            c["falsified"].pop("outside_samples")
            extra_val = c["falsified"]
        n = lazy["validation"].sizes["sample"]
        keep = drawn_indices(n, outside, max_figure_samples)
        groups["validation"] = lazy["validation"].isel(sample=keep).load()
        validation_counts = (n, int((lazy["validation"]["status"] != 0).sum()))
    else:
        validation_counts = None
    if "corners" in lazy:
        c = containment_of(lazy["corners"], targets)
        extra["corners_in_bounds"] = {k: v for k, v in c["bounds"].items() if k != "outside_samples"}
        if "falsified" in c:
            extra["corners_in_falsified"] = {k: v for k, v in c["falsified"].items() if k != "outside_samples"}
    if extra_val is not None:
        extra["validation_in_falsified"] = extra_val
    claims = headline_claims(ref["time"].values, *(bounds[f"{s}_{side}"].values for s in "xyu" for side in ("lower", "upper")),
                             ref["x_hat"].values, ref["y_hat"].values, ref["u_hat"].values,
                             containment={k: v["fraction_inside"] for k, v in (contained or {}).items()})
    attrs = dict(zarr.open_group(path, mode="r").attrs)
    falsification = json.loads(groups["falsified"].attrs["record"]) if "falsified" in groups else None
    timings = json.loads(bounds.attrs.get("timings", "{}")) or None
    files = write_report(groups, Path(out_dir), claims=[c.to_dict() for c in claims], containment=contained,
                         falsification=falsification, timings=timings, validation_counts=validation_counts)
    summary_path = Path(out_dir) / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary.update({"store": str(path), "config_hash": attrs["config_hash"], "vertices": json.loads(bounds.attrs.get("vertices", "{}")),
                    "failed_samples": int(bounds.attrs.get("failed_samples", 0)), **extra})
    summary_path.write_text(json.dumps(summary, indent=2, default=float))
    if extra:
        with open(Path(out_dir) / "summary.md", "a") as md:
            md.write(_containment_markdown(extra))
    return files


_EXTRA_TITLES = {"corners_in_bounds": "the 4096 box corners in the sampled bounds",
                 "corners_in_falsified": "the 4096 box corners in the falsified bounds",
                 "validation_in_falsified": "the validation set P_s in the falsified bounds"}


def _containment_markdown(extra: dict) -> str:
    """The harder validation sets: sampled bounds are not guaranteed, so corners may leave them."""
    lines = ["", "## Harder validation sets", "",
             "| set | quantity | points outside | trajectories wholly inside | worst excess / bound width |",
             "|---|---|---|---|---|"]
    for key, per in extra.items():
        for sym, c in per.items():
            lines.append(f"| {_EXTRA_TITLES.get(key, key)} | {sym} | {1 - c['fraction_inside']:.2e} | "
                         f"{100 * c['trajectories_inside']:.1f} % | {c['worst_excess_relative']:.2e} |")
    return "\n".join(lines) + "\n"
