"""``sts-reach report``: read a finished store, check containment, build the claims, write the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from sts_core.claims import headline_claims
from sts_core.validation import containment

from .report import write_report

SYSTEM_DIMS = {"x": "state", "y": "output", "u": "input"}


def _open(path: Path, group: str) -> xr.Dataset | None:
    if not (path / group / "zarr.json").exists():
        return None
    return xr.open_zarr(path, group=group, consolidated=False)


def containment_of(values: xr.Dataset, bounds: xr.Dataset) -> dict[str, dict]:
    """Fraction of (sample, time, component) points of each of x, y, u inside Proposition 1's bounds."""
    ok = values["status"].values == 0
    out = {}
    for sym, dim in SYSTEM_DIMS.items():
        V = values[sym].values.copy()
        V[~ok] = np.nan  # failed samples: excluded and counted
        out[sym] = containment(V, bounds[f"{sym}_lower"].values, bounds[f"{sym}_upper"].values,
                               names=list(bounds[dim].values)).to_dict()
    return out


def report_from_store(store_path: str | Path, out_dir: Path) -> list[Path]:
    path = Path(store_path)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    groups = {g: ds for g in ("reference", "bounds", "validation", "corners", "falsified")
              if (ds := _open(path, g)) is not None}
    if "bounds" not in groups:
        raise FileNotFoundError(f"{path}: the analysis has not finished (no bounds group); run `sts-reach run`")
    groups = {g: ds.load() for g, ds in groups.items()}
    ref, bounds = groups["reference"], groups["bounds"]
    contained = containment_of(groups["validation"], bounds) if "validation" in groups else None
    extra: dict = {}
    if "corners" in groups:
        extra["corners_in_bounds"] = containment_of(groups["corners"], bounds)
    if "falsified" in groups:
        if "validation" in groups:
            extra["validation_in_falsified"] = containment_of(groups["validation"], groups["falsified"])
        if "corners" in groups:
            extra["corners_in_falsified"] = containment_of(groups["corners"], groups["falsified"])
    claims = headline_claims(ref["time"].values, *(bounds[f"{s}_{side}"].values for s in "xyu" for side in ("lower", "upper")),
                             ref["x_hat"].values, ref["y_hat"].values, ref["u_hat"].values,
                             containment={k: v["fraction_inside"] for k, v in (contained or {}).items()})
    attrs = dict(zarr.open_group(path, mode="r").attrs)
    falsification = json.loads(groups["falsified"].attrs["record"]) if "falsified" in groups else None
    timings = json.loads(bounds.attrs.get("timings", "{}")) or None
    files = write_report(groups, Path(out_dir), claims=[c.to_dict() for c in claims], containment=contained,
                         falsification=falsification, timings=timings)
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
