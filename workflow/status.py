"""``sts-reach status``: what a store holds and what is missing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from storage.lock import RunLock
from storage.schema import SCHEMA_VERSION
from storage.store import Store, StoreError, store_attrs

from .config import derived_groups_wanted, sample_groups

KINDS = {"sts-reach comparison": "comparison", "sts-reach tune": "search"}  # stores of designs


def store_status(path: str | Path, verify: bool = False) -> dict:
    """Chunks done, missing and damaged per sample group; ``verify`` also reads every chunk back."""
    path = Path(path)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    attrs = store_attrs(path)
    writing = RunLock(path).live_holder()
    if writing is not None:  # read as it is now: groups may appear or be replaced meanwhile
        try:
            out = _store_status(path, attrs, verify)
        except (OSError, StoreError, ValueError, KeyError):  # a group replaced while it was read
            out = {"store": str(path), "complete": False}
        return {**out, "writing": {k: writing.get(k) for k in ("host", "pid")}}
    return _store_status(path, attrs, verify)


def _store_status(path: Path, attrs: dict, verify: bool) -> dict:
    if attrs.get("kind") in KINDS and attrs.get("schema_version") == SCHEMA_VERSION:
        return comparison_status(path, verify, KINDS[attrs["kind"]])
    if attrs.get("schema_version") != SCHEMA_VERSION:
        raise StoreError(f"{path}: store schema version {attrs.get('schema_version')}, this sts-reach reads {SCHEMA_VERSION}")
    store = Store(path, json.loads(attrs["config"]), attrs["config_hash"])
    out = {"store": str(path), "config_hash": attrs["config_hash"], "version": attrs.get("sts_reach_version"),
           "groups": {}}
    complete = True
    for group in ("samples", "validation", "corners"):
        if not (path / group).exists():
            continue
        bad = store.group_damage(group)
        if bad:  # the next run removes it and computes it again
            out["groups"][group] = {"damaged_metadata": bad, "complete": 0}
            complete = False
            continue
        n, missing, damaged = store.chunk_state(group, verify=verify)
        status = store.read_region(group, "status", slice(None))
        out["groups"][group] = {"chunks": n, "complete": n - len(missing),
                                "missing": missing, "damaged": damaged,
                                "failed_samples": int(np.sum(status > 0)), "repairs": store.repairs(group)}
        complete &= not missing
    for group in ("reference", "bounds", "convergence", "falsified", "sensitivity", "requirements", "guaranteed"):
        present = (path / group).exists()
        bad = store.group_damage(group, verify=verify and group != "reference") if present else []
        out["groups"][group] = {"present": present and not bad, **({"damaged": bad} if bad else {})}
        complete &= not bad
    if out["groups"]["requirements"]["present"]:  # the questions last asked of the store, and their answers
        from .report.summary import requirements_rows

        rows = requirements_rows(path)
        out["groups"]["requirements"]["verdicts"] = {r["name"]: r["verdict"] for r in rows}
    config = json.loads(attrs["config"])  # complete: every group this configuration asks for is written
    complete &= all(g in out["groups"] for g in sample_groups(config))
    complete &= all(out["groups"][g]["present"] for g in derived_groups_wanted(config))
    out["complete"] = bool(complete)
    return out


def comparison_status(path: Path, verify: bool = False, kind: str = "comparison") -> dict:
    """A comparison's (or a search's) store: the status of every design's store, and whether the ranking
    (and a search's ``screen``) is written."""
    designs = {}
    if (path / "designs").is_dir():
        for d in sorted(p for p in (path / "designs").iterdir() if (p / "zarr.json").exists()):
            designs[d.name] = store_status(d, verify)
    ranked = (path / "ranking" / "zarr.json").exists()
    names, failed = {}, []
    if ranked:
        import xarray as xr

        b = xr.open_zarr(path, group="bounds", consolidated=False)
        names = dict(zip((str(k) for k in b["design_key"].values), (str(n) for n in b["controller"].values)))
        failed = [str(n) for n, s in zip(b["controller"].values, b["status"].values) if s != 0]
    for key, st in designs.items():
        st["design"] = names.get(key)
    out = {"store": str(path), "kind": kind, "designs": designs,
           "ranking": {"present": ranked, "failed_designs": failed},
           "complete": bool(ranked) and len(failed) < len(names)}
    if kind == "search":
        out["screen"] = {"present": (path / "screen" / "zarr.json").exists()}
        out["complete"] &= out["screen"]["present"]
    return out
