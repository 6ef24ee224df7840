"""The on-disk dataset: a Zarr v3 store of xarray groups, created as a template
before any compute, written chunk by chunk into regions, with a completion record per chunk.

Every Zarr call of the project is in this package. Rules it keeps:
- the root attributes hold the full configuration (JSON) and its hash; a store made with another
  configuration is refused with the keys that differ, never overwritten or mixed;
- a chunk counts as done only through its completion record, written after its data (Zarr
  omits chunks that hold only the fill value, so files say nothing about completeness);
- sample chunks of every array are aligned with the task chunks, so concurrent writers never share
  a Zarr chunk; a per-chunk array (first dimension ``chunk``) and the completion record have one
  Zarr chunk per task chunk.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import xarray as xr
import zarr
from zarr.core.sync import sync

from .faults import die_point, hold_point
from .schema import COMPLETION, SCHEMA_VERSION, Schema

_ZARR = dict(zarr_format=3, consolidated=False)


class StoreError(RuntimeError):
    """The store cannot be used as asked (another configuration, incomplete, damaged)."""


class StoreMismatch(StoreError):
    """The store was made with another configuration."""


class StoreDamaged(StoreError):
    """A file of the store cannot be read: the message names it and says what to do."""


ROOT_DAMAGED = ("it holds the store's configuration, which sts-reach cannot rebuild: restore the file from a copy, "
                "or start again with another --store")


def store_attrs(path: str | Path) -> dict:
    """The root attributes of the store at ``path``; :class:`StoreDamaged` naming its ``zarr.json`` when that
    is not readable Zarr metadata."""
    path = Path(path)
    try:
        return dict(json.loads((path / "zarr.json").read_text(encoding="utf-8")).get("attributes", {}))
    except (ValueError, AttributeError) as exc:  # not UTF-8, not JSON, not an object
        raise StoreDamaged(f"{path / 'zarr.json'}: damaged, not Zarr metadata ({type(exc).__name__}); "
                           + ROOT_DAMAGED) from None


def damaged_metadata(folder: Path) -> list[str]:
    """The ``zarr.json`` files under ``folder`` (a group of the store) that are not readable Zarr metadata:
    not UTF-8, not JSON, or not an object with its ``node_type``."""
    bad = []
    for f in sorted([folder / "zarr.json", *folder.glob("*/zarr.json"), *folder.glob("*/*/zarr.json")]):
        try:
            meta = json.loads(f.read_text(encoding="utf-8"))
            if not isinstance(meta, dict) or meta.get("node_type") not in ("group", "array"):
                raise ValueError
        except (ValueError, OSError):
            bad.append(str(f.relative_to(folder.parent)))
    return bad


def _flatten(d: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(stored: dict, wanted: dict) -> list[str]:
    """One line per key that differs; a text of several lines (a model file's) by its first differing line."""
    a, b = _flatten(stored), _flatten(wanted)
    out = []
    for k in sorted(set(a) | set(b)):
        old, new = a.get(k, "<absent>"), b.get(k, "<absent>")
        if old == new:
            continue
        if isinstance(old, str) and isinstance(new, str) and "\n" in old + new:
            lines_a, lines_b = old.splitlines(), new.splitlines()
            n = next((i for i, (x, y) in enumerate(zip(lines_a, lines_b)) if x != y), min(len(lines_a), len(lines_b)))
            line = lambda ls: repr(ls[n].strip()) if n < len(ls) else "<no line>"  # noqa: E731
            out.append(f"{k}: line {n + 1}: stored {line(lines_a)}, requested {line(lines_b)}")
        else:
            out.append(f"{k}: stored {old!r}, requested {new!r}")
    return out


def _coords(schema: Schema, dims: Iterable[str], time: np.ndarray) -> dict[str, xr.DataArray]:
    out = {}
    for dim in dims:
        if dim == "time":
            out["time"] = xr.DataArray(time, dims="time", attrs={"units": "s", "long_name": "time"})
        elif dim == "t":
            out["t"] = xr.DataArray(time, dims="t", attrs={"units": "s", "long_name": schema.coords["t"][1]})
        elif dim in schema.coord_values:
            values = schema.coord_values[dim]
            units = schema.coords[dim][0]
            out[dim] = xr.DataArray(np.array(values, dtype=object if all(isinstance(v, str) for v in values) else None),
                                    dims=dim, attrs={"long_name": schema.coords[dim][1], **({"units": units} if units else {})})
    return out


def make_dataset(schema: Schema, group: str, data: dict[str, np.ndarray], time: np.ndarray) -> xr.Dataset:
    """An xarray Dataset of ``group`` with the schema's dims, coordinates, units and long names."""
    variables = {}
    for name, values in data.items():
        dims, units, long_name = schema.variables[group][name]
        variables[name] = xr.Variable(dims, values, attrs={"units": units, "long_name": long_name})
    ds = xr.Dataset(variables)
    return ds.assign_coords(_coords(schema, ds.dims, time))


def _dims(arr: zarr.Array) -> tuple[str, ...]:
    """The dimension names of a Zarr array (xarray writes them into its metadata)."""
    return tuple(arr.metadata.dimension_names)


# the numbers of a small group: Zstandard as Zarr's default, then a checksum, so that a damaged file fails to read
# (``status --verify``, ``run --verify``) rather than decompressing to other numbers
SMALL_GROUP_CODECS = (zarr.codecs.ZstdCodec(level=0, checksum=False), zarr.codecs.Crc32cCodec())


def small_group_encoding(ds: xr.Dataset) -> dict[str, dict]:
    """xarray's ``to_zarr`` encoding of a small group: :data:`SMALL_GROUP_CODECS` for every numeric variable
    without an encoding of its own."""
    return {name: {**var.encoding, "compressors": SMALL_GROUP_CODECS} for name, var in ds.variables.items()
            if var.dtype.kind in "fiu" and "compressors" not in var.encoding}


def write_group(path: str | Path, group: str, ds: xr.Dataset, attrs: dict | None = None) -> None:
    """Write the small group ``group`` of the Zarr store at ``path`` whole, replacing it: written under a
    temporary name and renamed, so a crash never leaves half a group under the real name."""
    path = Path(path)
    die_point(f"group:{group}:before")
    ds = ds.copy()
    ds.attrs.update(attrs or {})
    tmp = f"{group}.partial"
    shutil.rmtree(path / tmp, ignore_errors=True)
    if not _write_arrays(path / tmp, ds):
        ds.to_zarr(path, group=tmp, mode="w", encoding=small_group_encoding(ds), **_ZARR)
    hold_point(f"group:{group}:written")
    _replace(path, group, path / tmp)


def tidy_leftovers(path: str | Path) -> list[str]:
    """Remove what killed writers left in the store at ``path``: groups under their temporary names
    (``<group>.partial``, ``<group>.removed-<pid>``); never read as groups, they only take space. The
    caller holds the store's lock. The names removed."""
    gone = []
    for f in leftovers(path):
        shutil.rmtree(f, ignore_errors=True)
        gone.append(str(f.relative_to(path)))
    return gone


def leftovers(path: str | Path) -> list[Path]:
    """The folders of groups that killed writers left under their temporary names (:func:`tidy_leftovers`)."""
    import re

    return [f for folder in [Path(path), *Path(path).glob("*/")] for f in (folder.iterdir() if folder.is_dir() else [])
            if f.is_dir() and re.search(r"\.(partial|removed-\d+)$", f.name)]


def _replace(path: Path, group: str, new: Path | None) -> None:
    """Put the folder ``new`` in the place of ``group`` (None: remove it): the old one is renamed away
    first, so that no moment leaves half a group under its name (a run killed in between leaves none)."""
    old = path / f"{group}.removed-{os.getpid()}"
    shutil.rmtree(old, ignore_errors=True)
    if (path / group).exists():
        (path / group).rename(old)
        hold_point(f"group:{group}:swapping")
    if new is not None:
        new.rename(path / group)
    shutil.rmtree(old, ignore_errors=True)


def _write_arrays(folder: Path, ds: xr.Dataset) -> bool:
    """``ds`` as a Zarr group at ``folder`` with Zarr directly, every array at once (Zarr's asynchronous
    API): the metadata and chunks xarray's ``to_zarr`` writes, in half its time (it creates one array after
    the other; tests/storage/test_store.py compares the two byte for byte). False, writing nothing, for
    what only xarray's writer handles here (non-index coordinates, encodings, other dtypes, empty arrays)."""
    from xarray.backends.zarr import FillValueCoder
    from zarr.storage import LocalStore

    coords = set(ds.coords)
    if (coords - set(ds.dims)) or any(v.encoding for v in ds.variables.values()):
        return False
    arrays = []
    for name, var in ds.variables.items():
        values, attrs = var.values, dict(var.attrs)
        kind = values.dtype.kind
        if values.size == 0 or values.ndim == 0 or kind not in "fiuOT" or "_FillValue" in attrs:
            return False
        if kind == "f":
            fill, dtype = np.nan, values.dtype
            attrs["_FillValue"] = FillValueCoder.encode(np.nan, values.dtype)
        elif kind in "iu":
            fill, dtype = 0, values.dtype
        else:
            if not all(isinstance(v, str) for v in values.ravel()):
                return False
            fill, dtype = "", str
        arrays.append((str(name), values, dtype, fill, attrs, var.dims,
                       SMALL_GROUP_CODECS if kind in "fiu" else "auto"))

    async def write() -> None:
        store = LocalStore(str(folder))
        await zarr.api.asynchronous.open_group(store=store, mode="w", zarr_format=3, attributes=dict(ds.attrs))

        async def one(name, values, dtype, fill, attrs, dims, compressors):
            arr = await zarr.api.asynchronous.create_array(store=store, name=name, shape=values.shape, dtype=dtype,
                                                           chunks=values.shape, fill_value=fill, attributes=attrs,
                                                           dimension_names=dims, zarr_format=3,
                                                           compressors=compressors)
            await arr.setitem(Ellipsis, values)

        await asyncio.gather(*(one(*a) for a in arrays))

    sync(write())
    return True


def open_group(path: str | Path, group: str) -> xr.Dataset | None:
    """A stored group, lazy and read by Zarr when loaded (no dask graph: a small group or a block of a
    large one loads in a few ms); None when the store lacks it."""
    if not (Path(path) / group / "zarr.json").exists():
        return None
    return xr.open_zarr(path, group=group, consolidated=False, chunks=None)


@dataclass(frozen=True)
class Store:
    """A store at ``path`` bound to one configuration (its canonical JSON and hash)."""

    path: Path
    config: dict
    config_hash: str

    # --- creation and opening -------------------------------------------------------------
    @classmethod
    def open_or_create(cls, path: str | Path, config: dict, config_hash: str, version: str) -> "Store":
        """Open the store at ``path`` for this configuration, or create it; refuse another's."""
        path = Path(path)
        if path.exists():
            if not (path / "zarr.json").is_file():
                raise StoreError(f"{path}: exists and is not an sts-reach store (no zarr.json); use another --store")
            attrs = store_attrs(path)
            if "config" not in attrs:
                raise StoreError(f"{path}: exists and is not an sts-reach store (no configuration in its attributes)")
            if attrs.get("schema_version") != SCHEMA_VERSION:
                raise StoreError(f"{path}: written with store schema version {attrs.get('schema_version')}, and this "
                                 f"sts-reach reads and writes version {SCHEMA_VERSION}; it is left untouched. "
                                 "Use another --store path.")
            if attrs.get("config_hash") != config_hash:
                diff = config_differences(json.loads(attrs["config"]), config)
                raise StoreMismatch(
                    f"{path} was made with another configuration (hash {attrs.get('config_hash')}, requested "
                    f"{config_hash}); it is left untouched. Differences:\n  " + "\n  ".join(diff)
                    + "\nUse another --store path, or the store's own configuration.")
            return cls(path, config, config_hash)
        # Made under a temporary name and renamed: a run killed here leaves no half-made store.
        tmp = path.with_name(path.name + f".partial-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        root = zarr.open_group(tmp, mode="w-", zarr_format=3)
        root.attrs.update({"config": json.dumps(config, sort_keys=True), "config_hash": config_hash,
                           "sts_reach_version": version, "schema_version": SCHEMA_VERSION,
                           "title": "sts-reach: sensitivity-based reachability under parameter uncertainty"})
        try:
            tmp.rename(path)
        except OSError:  # another process created it meanwhile: open theirs (and check it)
            shutil.rmtree(tmp, ignore_errors=True)
            return cls.open_or_create(path, config, config_hash, version)
        return cls(path, config, config_hash)

    def _group_exists(self, group: str) -> bool:
        return (self.path / group / "zarr.json").exists()

    # --- small, eagerly written groups ----------------------------------------------------
    def write_group(self, group: str, ds: xr.Dataset, attrs: dict | None = None) -> None:
        """Write a small group whole (``reference``, ``bounds``, ``convergence``, ``falsified``), replacing it.

        These groups are deterministic functions of the configuration and of complete sample
        groups, so rewriting them is safe; they are written to a temporary group and renamed, so a
        crash never leaves half a group behind under the real name.
        """
        write_group(self.path, group, ds, attrs)

    def has_group(self, group: str) -> bool:
        return self._group_exists(group)

    def final_group(self) -> str:
        """The group of the final bounds: the refined ones ("falsified") when the refinement ran, else "bounds"."""
        return "falsified" if self.has_group("falsified") else "bounds"

    def remove_group(self, group: str) -> None:
        """Remove a derived group (renamed away first: no half group is ever left under its name)."""
        _replace(self.path, group, None)

    # --- chunked sample groups ------------------------------------------------------------
    def init_sample_group(self, schema: Schema, group: str, p: np.ndarray, time: np.ndarray, chunk_size: int,
                          variables: dict[str, tuple[int, ...]]) -> None:
        """Create the template of a sample group (metadata, ``p``, coordinates) before any compute.

        ``variables`` maps each chunked variable to its shape after its first axis: ``sample``, or
        ``chunk`` for a summary of each task chunk (one row per chunk, written with it). If the group
        exists, its ``p`` must equal the given one exactly (it is a function of the configuration).
        """
        n = len(p)
        n_chunks = -(-n // chunk_size)
        if self._group_exists(group):
            existing = self.open(group)
            if existing.sizes.get("sample") != n or not np.array_equal(existing["p"].values, p):
                raise StoreError(f"{self.path}/{group}: its parameter samples differ from this configuration's")
            return
        import dask.array as da  # here: 0.4 s of imports that status, report and a refusal never need

        data = {"p": p}
        for name, shape in variables.items():
            per_chunk = schema.variables[group][name][0][0] == "chunk"
            rows, size = (n_chunks, 1) if per_chunk else (n, chunk_size)
            data[name] = da.full((rows,) + shape, np.nan, chunks=(size,) + shape)
        data["status"] = da.full((n,), -1, chunks=chunk_size, dtype="i1")
        arrays = sorted([*variables, "status"])
        ds = make_dataset(schema, group, data, time)
        ds.attrs.update({"chunk_size": chunk_size, "n_chunks": n_chunks, "n_samples": n})
        for name in ds.data_vars:  # chunked exactly like the tasks along `sample` (one row per `chunk`), whole otherwise
            first = ds[name].dims[0]
            if first in ("sample", "chunk"):
                ds[name].encoding["chunks"] = (chunk_size if first == "sample" else 1,) + ds[name].shape[1:]
            if ds[name].dtype.kind == "f" and name != "p":
                # a checksum instead of Zstandard, which saves 4-5 % of a chunk of trajectories or sensitivities
                # and costs ~2 ms per MB to write and ~1.5 to read, each time a phase reads them; the checksum
                # costs ~0.3 ms per MB and makes a damaged chunk file fail to read (``verify``)
                ds[name].encoding["compressors"] = [zarr.codecs.Crc32cCodec()]
        ds["status"].encoding["fill_value"] = -1
        record = make_dataset(schema, COMPLETION, {
            "chunk_complete": da.zeros((n_chunks,), chunks=1, dtype="i1"),
            "chunk_nbytes": da.full((n_chunks, len(arrays)), -1, chunks=(1, len(arrays)), dtype="i8")}, time)
        record = record.assign_coords(chunk_array=xr.DataArray(np.array(arrays, dtype=object), dims="chunk_array",
                                                               attrs={"long_name": schema.coords["chunk_array"][1]}))
        record["chunk_complete"].encoding.update(chunks=(1,), fill_value=0)
        record["chunk_nbytes"].encoding.update(chunks=(1, len(arrays)), fill_value=-1)
        tmp = f"{group}.partial"
        shutil.rmtree(self.path / tmp, ignore_errors=True)
        ds.to_zarr(self.path, group=tmp, compute=False, mode="w-", **_ZARR)
        record.to_zarr(self.path, group=f"{tmp}/{COMPLETION}", compute=False, mode="w-", **_ZARR)
        hold_point(f"template:{group}")
        (self.path / tmp).rename(self.path / group)  # whole template or none

    def chunk_slice(self, group: str, chunk: int) -> slice:
        attrs = self.group_attrs(group)
        size, n = attrs["chunk_size"], zarr.open_array(self.path / group / "status", mode="r").shape[0]
        return slice(chunk * size, min((chunk + 1) * size, n))

    def write_chunk(self, group: str, chunk: int, data: dict[str, np.ndarray]) -> None:
        """Write one chunk's data into its region, then (only then) its completion record: the size of
        each array's chunk file, and the flag."""
        hold_point(f"chunk:{group}:{chunk}")
        region = self.chunk_slice(group, chunk)
        # with Zarr directly: xarray's region write re-read every array's metadata, 0.12-0.16 s for a chunk of 50
        # samples with sensitivities against 0.07-0.10 s
        async def one(g, name: str):
            arr = await g.getitem(name)
            if arr.metadata.dimension_names[0] == "chunk":
                await arr.setitem(slice(chunk, chunk + 1), data[name][None])
            else:
                await arr.setitem(region, data[name])
            hold_point(f"chunk:{group}:{chunk}:{name}")
            return name, arr

        async def write() -> dict:  # every array at once, as Zarr's asynchronous API allows: 20 ms less a chunk of P_b
            g = await zarr.api.asynchronous.open_group(self.path / group, mode="r+")
            return dict(await asyncio.gather(*(one(g, name) for name in data)))

        opened = sync(write())
        record = zarr.open_group(self.path / group / COMPLETION, mode="r+")
        record["chunk_nbytes"][chunk] = self._chunk_file_sizes(group, [chunk], opened)[0]
        die_point(f"chunk:{group}:{chunk}:data")
        record["chunk_complete"][chunk] = 1

    def chunk_arrays(self, group: str) -> list[str]:
        """The chunked arrays of ``group`` whose files the completion record describes."""
        return [str(v) for v in zarr.open_array(self.path / group / COMPLETION / "chunk_array", mode="r")[:]]

    def _chunk_file_sizes(self, group: str, chunks: list[int], opened: dict | None = None) -> np.ndarray:
        """Bytes of each chunked array's file for each of ``chunks``, (len(chunks), n_arrays); 0 where
        Zarr wrote none (a chunk of only the fill value). ``opened``: arrays of the group already open."""
        names, opened = self.chunk_arrays(group), opened or {}
        sizes = np.zeros((len(chunks), len(names)), dtype="i8")
        for j, name in enumerate(names):
            folder = self.path / group / name
            arr = opened[name] if name in opened else zarr.open_array(folder, mode="r")
            for i, c in enumerate(chunks):
                f = folder / arr.metadata.encode_chunk_key((c,) + (0,) * (arr.ndim - 1))
                sizes[i, j] = f.stat().st_size if f.exists() else 0
        return sizes

    def read_region(self, group: str, name: str, region: slice) -> np.ndarray:
        """``group/name`` over a sample region (a chunk region for a per-chunk array), read with Zarr directly.

        No dask here: inside a ``distributed`` worker a dask read would be sent to the cluster, and
        the waiting task secedes from the worker's thread pool, so the worker starts another task
        and several run at once on one core (each one 2–4 times slower).
        """
        return np.asarray(zarr.open_array(self.path / group / name, mode="r")[region])

    def read_rows(self, group: str, name: str, rows: np.ndarray) -> np.ndarray:
        """``group/name`` at the sample indices ``rows`` (any order, repeats allowed), read with Zarr."""
        rows = np.asarray(rows, dtype=np.int64)
        if not len(rows):
            arr = zarr.open_array(self.path / group / name, mode="r")
            return np.empty((0,) + arr.shape[1:], dtype=arr.dtype)
        unique, inverse = np.unique(rows, return_inverse=True)
        arr = zarr.open_array(self.path / group / name, mode="r")
        return np.asarray(arr.oindex[unique])[inverse.reshape(-1)]

    def group_attrs(self, group: str) -> dict:
        return dict(zarr.open_group(self.path / group, mode="r").attrs)

    def completed(self, group: str) -> np.ndarray:
        """The completion record of ``group`` as a boolean array over its chunks."""
        arr = zarr.open_array(self.path / group / COMPLETION / "chunk_complete", mode="r")
        return np.asarray(arr[:]) == 1

    def chunk_state(self, group: str, verify: bool = False) -> tuple[int, list[int], list[int]]:
        """(number of chunks, missing, damaged): a chunk is missing without a completion record or when
        its files on disk do not match it (then it is damaged too); ``verify`` reads every chunk back."""
        done = self.completed(group)
        damaged = self.damaged_chunks(group, np.flatnonzero(done), verify=verify)
        return int(done.size), sorted(set(np.flatnonzero(~done).tolist()) | set(damaged)), damaged

    def missing_chunks(self, group: str, verify: bool = False) -> list[int]:
        """Chunks without a completion record, or whose files on disk do not match it."""
        return self.chunk_state(group, verify)[1]

    def damaged_chunks(self, group: str, chunks: Iterable[int], verify: bool = False) -> list[int]:
        """Chunks marked complete whose files are missing or have another size than their completion
        record says (deleted or truncated); with ``verify``, also those whose data cannot be read back
        whole and finite. The size check reads no data, so its cost does not grow with the chunks'."""
        chunks = [int(c) for c in chunks]
        if not chunks:
            return []
        recorded = np.asarray(zarr.open_array(self.path / group / COMPLETION / "chunk_nbytes", mode="r")[:])[chunks]
        on_disk = self._chunk_file_sizes(group, chunks)
        bad = [c for c, r, d in zip(chunks, recorded, on_disk) if np.any(r < 0) or not np.array_equal(r, d)]
        if verify:
            bad = sorted(set(bad) | set(self._unreadable_chunks(group, chunks)))
        return bad

    def _unreadable_chunks(self, group: str, chunks: list[int]) -> list[int]:
        bad = []
        g = zarr.open_group(self.path / group, mode="r")
        names = [k for k in g.array_keys() if _dims(g[k])[:1] == ("sample",) and k != "p"]
        per_chunk = [k for k in g.array_keys() if _dims(g[k])[:1] == ("chunk",)]
        for c in chunks:
            region = self.chunk_slice(group, int(c))
            try:
                status = g["status"][region]
                damaged = bool(np.any(status < 0))
                for name in names:
                    values = g[name][region]
                    if damaged or (name != "status" and np.any(np.isnan(values[status == 0]))):
                        damaged = True
                        break
                for name in per_chunk:  # the chunk's summaries (their NaN: a failed sample's, allowed)
                    g[name][int(c)]
            except Exception:  # a truncated or corrupt chunk file (its checksum, its encoding)
                damaged = True
            if damaged:
                bad.append(int(c))
        return bad

    def group_damage(self, group: str, verify: bool = False) -> list[str]:
        """What makes ``group`` unusable as a whole, as paths: a ``zarr.json`` that is not readable metadata, an
        array a sample group's completion record names that is missing, and with ``verify`` (a derived group)
        an array that cannot be read back whole. Empty: nothing (a damaged chunk of a sample group is not
        the group's: :meth:`chunk_state`)."""
        folder = self.path / group
        if not (folder / "zarr.json").exists():
            return [f"{group}/zarr.json (missing)"]
        bad = damaged_metadata(folder)
        if bad:
            return bad
        if (folder / COMPLETION / "zarr.json").exists():  # a sample group
            try:
                names = self.chunk_arrays(group)
            except Exception as exc:
                return [f"{group}/{COMPLETION}/chunk_array ({type(exc).__name__})"]
            return [f"{group}/{n} (missing)" for n in [*names, "p"] if not (folder / n / "zarr.json").exists()]
        if verify:
            g = zarr.open_group(folder, mode="r")
            for name in sorted(g.array_keys()):
                try:
                    g[name][...]
                except Exception as exc:
                    bad.append(f"{group}/{name} ({type(exc).__name__}: {str(exc)[:80]})")
        return bad

    def note_repair(self, group: str, chunks: Iterable[int], how: str) -> None:
        """Add to the completion record's log that ``chunks`` of ``group`` were found damaged (``how``: by their
        file sizes, or "verified": read back) and are to be computed again."""
        import time

        g = zarr.open_group(self.path / group / COMPLETION, mode="r+")
        log = list(g.attrs.get("repairs", []))
        log.append({"chunks": [int(c) for c in chunks], "found_by": how,
                    "at": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())})
        g.attrs["repairs"] = log

    def repairs(self, group: str) -> list[dict]:
        """The log of :meth:`note_repair` of a sample group."""
        return list(zarr.open_group(self.path / group / COMPLETION, mode="r").attrs.get("repairs", []))

    def invalidate_chunks(self, group: str, chunks: Iterable[int]) -> None:
        """Clear the completion record of chunks found damaged, so that they are recomputed."""
        g = zarr.open_group(self.path / group / COMPLETION, mode="r+")
        for c in chunks:
            g["chunk_complete"][int(c)] = 0
            g["chunk_nbytes"][int(c)] = -1

    def open(self, group: str) -> xr.Dataset:
        """The group as a lazy, dask-backed xarray Dataset."""
        return xr.open_zarr(self.path, group=group, **{"consolidated": False})

    def require_complete(self, group: str) -> None:
        """Refuse an incomplete group rather than narrowing results over missing chunks."""
        missing = self.missing_chunks(group)
        if missing:
            raise StoreError(f"{self.path}/{group}: {len(missing)} chunk(s) not complete ({missing[:10]}…); "
                             "run `sts-reach run` again to compute them")

    def open_complete(self, group: str) -> xr.Dataset:
        """The group (:meth:`open`), refusing an incomplete one (:meth:`require_complete`)."""
        self.require_complete(group)
        return self.open(group)
