"""A finished store's rerun: what a run would find before it starts a cluster or builds the reference.

``sts-reach run`` on a store that holds every group its configuration asks, undamaged, with a report drawn
for that store and that configuration, computes nothing and draws nothing: it says so and answers from the
store (issue 37: a rerun in a second or two, not the ~20 s of a cluster, a reference and a report). Every
check here only reads; whatever it cannot confirm (a damaged or missing group or chunk, another
configuration, a run writing the store, a report file gone) leaves the decision to the full run, which
repairs and says what it found. ``--verify`` always takes the full run: it asks for every chunk to be read.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..config import RunConfig

# Imported by the command line before anything else (:func:`may_be_finished`), so the store's and the pipeline's
# modules (xarray, zarr, dask, SciPy) are imported where they are used: a new run starts its workers first.

STAMP = ".sts-reach-report.json"  # in the report's folder: the store, the configuration and the files it was drawn for


def may_be_finished(store_path: str | Path, out: str | Path | None) -> bool:
    """Whether a rerun could be answered from the store at all (two files exist): else nothing is imported to ask."""
    return (Path(store_path) / "zarr.json").is_file() and (out is None or (Path(out) / STAMP).is_file())


def group_stamp(store_path: str | Path) -> dict[str, int]:
    """Each group's ``zarr.json`` modification time (ns): a derived group is replaced whole when it is
    written again (and every one of them when a chunk is computed again), so its time changes."""
    path = Path(store_path)
    return {g: (path / g / "zarr.json").stat().st_mtime_ns
            for g in sorted(os.listdir(path)) if (path / g / "zarr.json").is_file()}


def store_finished(config: RunConfig, store_path: str | Path) -> bool:
    """Whether a run of ``config`` into ``store_path`` would compute nothing: the store is this configuration's
    (its identity), no run holds it, nothing half-written is in it, the reference and every sample group are
    undamaged and complete (by their completion records and file sizes, as a run checks), and every derived group
    the configuration asks is there, the requirements answered for this very configuration (``run_key``). Read
    only; the problem description is not built."""
    from storage.lock import RunLock
    from storage.schema import SCHEMA_VERSION
    from storage.store import Store, leftovers, store_attrs

    from ..config import DERIVED_GROUPS, derived_groups_wanted, sample_groups

    path = Path(store_path)
    if not (path / "zarr.json").is_file():
        return False
    attrs = store_attrs(path)
    if attrs.get("schema_version") != SCHEMA_VERSION or attrs.get("config_hash") != config.hash:
        return False
    if RunLock(path).live_holder() is not None or leftovers(path):
        return False
    store = Store(path, config.identity, config.hash)
    for group in ("reference", *sample_groups(config)):
        if not store.has_group(group) or store.group_damage(group):
            return False
    for group in sample_groups(config):
        if store.missing_chunks(group):
            return False
    present = {g for g in DERIVED_GROUPS if store.has_group(g)}
    if "requirements" not in present or store.group_attrs("requirements").get("run_key") != config.run_key:
        return False  # requirements asked but not answered, answered for another configuration, or none asked
    wanted = set(derived_groups_wanted(config, requirements=True))
    return wanted == present and not any(store.group_damage(g) for g in wanted)


def report_current(config: RunConfig, store_path: str | Path, out: str | Path) -> bool:
    """Whether ``out`` holds the report of this store as it is now, drawn for ``config``: its stamp names the
    store, the configuration's ``run_key`` and the groups' times, and every file it lists is there, whole."""
    try:
        stamp = json.loads((Path(out) / STAMP).read_text(encoding="utf-8"))
        return (stamp["store"] == str(Path(store_path).resolve()) and stamp["run_key"] == config.run_key
                and stamp["groups"] == group_stamp(store_path)
                and all((Path(out) / name).is_file() and (Path(out) / name).stat().st_size == size
                        for name, size in stamp["files"].items()))
    except (OSError, ValueError, KeyError, TypeError):
        return False


def stamp_report(config: RunConfig, store_path: str | Path, out: str | Path, files: list[Path]) -> None:
    """Record in ``out`` what its report was drawn from (:func:`report_current`), replacing any stamp at once."""
    from ..report.files import write_file

    out = Path(out)
    stamp = {"store": str(Path(store_path).resolve()), "run_key": config.run_key, "groups": group_stamp(store_path),
             "files": {str(Path(f).relative_to(out)): Path(f).stat().st_size for f in files}}
    write_file(out / STAMP, json.dumps(stamp, indent=1, sort_keys=True))
