"""The store's layout and rules, without running the model."""

import hashlib
import json

import numpy as np
import pytest
import xarray as xr
import zarr

from storage.schema import COMPLETION, Schema
from storage.store import Store, StoreError, StoreMismatch, config_differences
from sts_core.systems.sts import paper_problem
from sts_core.systems.sts.plugin import description

SCHEMA = Schema(description(paper_problem(tf=0.5, dt=0.25)))  # the STS names; the arrays below are synthetic


def _store(tmp_path, config=None):
    config = config or {"sampling": {"samples": 10}, "motion": {"tf": 3.5}}
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]
    return Store.open_or_create(tmp_path / "s.zarr", config, digest, "0")


def test_template_is_chunked_like_the_tasks(tmp_path):
    store = _store(tmp_path)
    time = np.linspace(0, 1, 5)
    p = np.random.default_rng(0).uniform(size=(10_000, 12))
    store.init_sample_group(SCHEMA, "samples", p, time, 50, {"x": (5, 6), "S_x": (5, 6, 12)})
    group = zarr.open_group(store.path / "samples", mode="r")
    for name, shape in (("p", (50, 12)), ("x", (50, 5, 6)), ("S_x", (50, 5, 6, 12)), ("status", (50,))):
        assert group[name].chunks == shape, name
    record = zarr.open_group(store.path / "samples" / COMPLETION, mode="r")
    assert record["chunk_complete"].chunks == (1,) and record["chunk_complete"].shape == (200,)
    ds = store.open("samples")
    assert "chunk_complete" not in ds and "chunk_nbytes" not in ds and "chunk" not in ds.dims  # bookkeeping apart
    assert ds.p.chunks[1] == (12,)  # whole along param: lazy per-sample maps need no rechunking
    assert ds.state.dtype.kind in "OT"  # variable-length strings, not fixed-width unicode
    assert store.missing_chunks("samples") == list(range(200))


def test_completion_record_is_written_after_the_data_and_only_counts_then(tmp_path):
    store = _store(tmp_path)
    time = np.linspace(0, 1, 3)
    store.init_sample_group(SCHEMA, "validation", np.ones((6, 12)), time, 3, {"x": (3, 6), "y": (3, 4), "u": (3, 4)})
    store.write_chunk("validation", 1, {"x": np.zeros((3, 3, 6)), "y": np.zeros((3, 3, 4)), "u": np.zeros((3, 3, 4)),
                                        "status": np.zeros(3, dtype="i1")})
    assert store.missing_chunks("validation") == [0]
    with pytest.raises(StoreError, match="1 chunk\\(s\\) not complete"):
        store.open_complete("validation")


def test_another_configuration_is_refused_naming_what_differs(tmp_path):
    _store(tmp_path, {"sampling": {"samples": 10}, "motion": {"tf": 3.5}})
    with pytest.raises(StoreMismatch, match="sampling.samples: stored 10, requested 20"):
        _store(tmp_path, {"sampling": {"samples": 20}, "motion": {"tf": 3.5}})
    assert config_differences({"a": {"b": 1}}, {"a": {"b": 1, "c": 2}}) == ["a.c: stored '<absent>', requested 2"]


def test_a_folder_that_is_not_a_store_is_refused(tmp_path):
    (tmp_path / "s.zarr").mkdir()
    (tmp_path / "s.zarr" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not an sts-reach store"):
        _store(tmp_path)
    assert (tmp_path / "s.zarr" / "notes.txt").read_text() == "mine"


def _written_validation_store(tmp_path):
    store = _store(tmp_path)
    time = np.linspace(0, 1, 3)
    store.init_sample_group(SCHEMA, "validation", np.ones((6, 12)), time, 3, {"x": (3, 6), "y": (3, 4), "u": (3, 4)})
    for c in (0, 1):
        store.write_chunk("validation", c, {"x": np.full((3, 3, 6), c + 0.5), "y": np.zeros((3, 3, 4)),
                                            "u": np.ones((3, 3, 4)), "status": np.zeros(3, dtype="i1")})
    return store


def test_completion_record_holds_each_file_size_and_the_check_reads_no_data(tmp_path, monkeypatch):
    store = _written_validation_store(tmp_path)
    rec = xr.open_zarr(store.path, group=f"validation/{COMPLETION}", consolidated=False)["chunk_nbytes"]
    assert list(rec.chunk_array.values) == ["status", "u", "x", "y"]
    sizes = rec.values
    # y is all zeros, but the fill value is NaN, so every array has a file for each chunk
    assert sizes.shape == (2, 4) and np.all(sizes > 0)
    assert sizes[0, 2] == (store.path / "validation" / "x" / "c" / "0" / "0" / "0").stat().st_size
    # the default check stats files only: it must not read chunk data
    monkeypatch.setattr(Store, "_unreadable_chunks", lambda *a: pytest.fail("read chunk data"))
    assert store.damaged_chunks("validation", [0, 1]) == []


def test_size_check_finds_deleted_and_truncated_files_and_verify_finds_corruption(tmp_path):
    store = _written_validation_store(tmp_path)
    x0 = store.path / "validation" / "x" / "c" / "0" / "0" / "0"
    x0.write_bytes(x0.read_bytes()[:-1])  # truncated
    (store.path / "validation" / "u" / "c" / "1" / "0" / "0").unlink()  # deleted
    assert store.damaged_chunks("validation", [0, 1]) == [0, 1]
    assert store.missing_chunks("validation") == [0, 1]

    store = _written_validation_store(tmp_path / "b")
    f = store.path / "validation" / "y" / "c" / "1" / "0" / "0"
    f.write_bytes(b"\0" * f.stat().st_size)  # same size, garbage: only reading it back tells
    assert store.damaged_chunks("validation", [0, 1]) == []
    assert store.damaged_chunks("validation", [0, 1], verify=True) == [1]
    store.invalidate_chunks("validation", [1])
    assert store.missing_chunks("validation") == [1]
    record = xr.open_zarr(store.path, group=f"validation/{COMPLETION}", consolidated=False)
    assert record["chunk_nbytes"].values[1].tolist() == [-1] * 4


def test_a_store_of_another_schema_version_is_refused_untouched(tmp_path):
    store = _store(tmp_path)
    root = zarr.open_group(store.path, mode="r+")
    root.attrs["schema_version"] = 1
    with pytest.raises(StoreError, match="schema version 1.*left untouched"):
        _store(tmp_path)
    assert zarr.open_group(store.path, mode="r").attrs["schema_version"] == 1


def _tree(folder):
    """Every file under ``folder``: zarr.json as parsed JSON, chunks as bytes."""
    from pathlib import Path

    out = {}
    for f in sorted(Path(folder).rglob("*")):
        if f.is_file():
            out[str(f.relative_to(folder))] = json.loads(f.read_text()) if f.name == "zarr.json" else f.read_bytes()
    return out


def _both_writers(tmp_path, ds, name="g"):
    from storage.store import _write_arrays, small_group_encoding

    assert _write_arrays(tmp_path / "fast" / name, ds)
    ds.to_zarr(tmp_path / "xarray", group=name, mode="w", zarr_format=3, consolidated=False,
               encoding=small_group_encoding(ds))
    return _tree(tmp_path / "fast" / name), _tree(tmp_path / "xarray" / name)


def test_small_groups_are_written_as_xarray_writes_them(tmp_path):
    """The fast writer of small groups (Zarr's asynchronous API, all arrays at once) against xarray's own
    to_zarr: the same files, metadata as parsed JSON and chunks byte for byte, for floats with NaN, int64
    and int8 variables, string and integer coordinates, and attributes of every JSON kind."""
    ds = xr.Dataset(
        {"a": (("time", "state"), np.where(np.eye(3, 6) > 0, np.nan, np.arange(18.0).reshape(3, 6)),
               {"units": "rad", "long_name": "a float"}),
         "b": (("mode",), np.arange(4, dtype=np.int64), {"units": "1", "long_name": "an int"}),
         "c": (("time",), np.array([1, 0, 1], dtype="i1"), {"units": "1", "long_name": "a flag"})},
        coords={"time": ("time", np.linspace(0, 1, 3), {"units": "s", "long_name": "time"}),
                "state": ("state", np.array(["θ1", "b", "c", "d", "e", "f"], dtype=object), {"long_name": "s"}),
                "mode": ("mode", np.arange(4), {"long_name": "m", "units": "1"})},
        attrs={"n": 3, "x": 0.5, "s": "text", "flag": True, "json": json.dumps({"k": [1, 2]})})
    fast, slow = _both_writers(tmp_path, ds)
    assert fast == slow
    assert set(fast) >= {"zarr.json", "a/zarr.json", "state/zarr.json"}


def test_a_runs_groups_are_written_as_xarray_writes_them(tmp_path):
    """Every small group of a short run, reopened and written by both writers: the same files (a new xarray
    or Zarr that writes otherwise fails here, not in a user's store)."""
    from workflow.config import RunConfig
    from workflow.run.executors import SerialExecutor
    from workflow.run.pipeline import run_analysis

    config = RunConfig.from_dict({"motion": {"tf": 0.3}, "sampling": {"samples": 8, "chunk_size": 4,
                                  "validation_samples": 4, "corners": False},
                                  "falsification": {"starts": 1, "max_calls": 2}})
    run_analysis(config, tmp_path / "s.zarr", SerialExecutor(), log=lambda m: None)
    groups = ("reference", "bounds", "convergence", "falsified", "sensitivity")
    for group in groups:
        ds = xr.open_zarr(tmp_path / "s.zarr", group=group, consolidated=False).load()
        for var in ds.variables.values():
            var.encoding = {}
        fast, slow = _both_writers(tmp_path, ds, group)
        assert fast == slow, group
        assert _tree(tmp_path / "s.zarr" / group) == fast, group  # the run's own files: the fast writer's
