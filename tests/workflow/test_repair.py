"""Nothing lost, nothing silently wrong (issue 28): damage that keeps a file's size repaired by
`run --verify`, damaged metadata one line and repaired, a run killed in the middle of each of its writes
(seeded, certain points: storage.faults), and two processes on one store.

Every rerun is compared with an uninterrupted run of the same configuration, array by array, in every
group of the store."""

from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from storage.lock import LOCK_NAME
from storage.schema import COMPLETION

from .conftest import SMALL, sts_reach
from .test_faults import _held_pid

GROUPS = ("reference", "samples", "validation", "bounds", "convergence", "sensitivity")


def store_arrays(store: Path) -> dict[str, np.ndarray]:
    """Every array of every group of a run store (completion records included), by "group/name"."""
    out = {}
    for group in GROUPS:
        if not (store / group / "zarr.json").exists():
            continue
        ds = xr.open_zarr(store, group=group, consolidated=False)
        out.update({f"{group}/{k}": ds[k].values for k in ds.variables})
        if (store / group / COMPLETION).exists():
            rec = xr.open_zarr(store, group=f"{group}/{COMPLETION}", consolidated=False)
            out.update({f"{group}/{COMPLETION}/{k}": rec[k].values for k in rec.variables})
    return out


def assert_identical(a: Path, b: Path) -> None:
    """Every group of store ``a`` array for array equal to ``b``'s, and no leftover of a killed writer."""
    A, B = store_arrays(a), store_arrays(b)
    assert A.keys() == B.keys()
    for k in A:
        np.testing.assert_array_equal(A[k], B[k], err_msg=k)
    leftovers = [p.name for p in a.iterdir() if ".partial" in p.name or ".removed-" in p.name]
    assert leftovers == [], leftovers


@contextmanager
def held_at(point: str, hold: Path, *args: str) -> Iterator[subprocess.Popen]:
    """``sts-reach *args`` in a process stopped at the hold point ``point`` (storage.faults), SIGKILLed on exit."""
    proc = subprocess.Popen([sys.executable, "-m", "workflow.cli", *args],
                            env={**os.environ, "STS_REACH_HOLD_AT": point, "STS_REACH_HOLD_FILE": str(hold)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _held_pid(hold, proc) == proc.pid
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def run(config: Path, store: Path, *extra: str, check: bool = True) -> subprocess.CompletedProcess:
    return sts_reach("run", "--config", str(config), "--store", str(store), "--serial", "--no-report", *extra,
                     check=check)


def chunk_file(store: Path, group: str, array: str, chunk: int) -> Path:
    arr = zarr.open_array(store / group / array, mode="r")
    return store / group / array / arr.metadata.encode_chunk_key((chunk,) + (0,) * (arr.ndim - 1))


def flip_bytes(path: Path, seed: int, n: int = 4) -> None:
    """Overwrite ``n`` bytes in the middle of a file with others (seeded): its size stays."""
    data = bytearray(path.read_bytes())
    rng = random.Random(seed)
    for _ in range(n):
        i = rng.randrange(len(data) // 4, 3 * len(data) // 4)
        data[i] = (data[i] + 1 + rng.randrange(255)) % 256
    path.write_bytes(bytes(data))


@pytest.fixture
def copy_of(tmp_path, reference_store):
    def make(name: str = "copy.zarr") -> Path:
        store = tmp_path / name
        shutil.copytree(reference_store, store)
        return store
    return make


def test_damage_that_keeps_the_size_is_found_by_verify_and_repaired_bit_identically(tmp_path, small_config, copy_of,
                                                                                     reference_store):
    store = copy_of()
    target = chunk_file(store, "samples", "S_x", 1)
    size = target.stat().st_size
    flip_bytes(target, seed=28)
    assert target.stat().st_size == size
    # the sizes alone cannot see it: status and a plain run find nothing (the limit --verify is for)
    assert json.loads(sts_reach("status", "--store", str(store)).stdout)["complete"] is True
    assert json.loads(run(small_config, store).stdout)["computed_chunks"]["samples"] == 0
    verified = json.loads(sts_reach("status", "--store", str(store), "--verify", check=False).stdout)
    assert verified["groups"]["samples"]["damaged"] == [1] and verified["complete"] is False
    out = json.loads(run(small_config, store, "--verify").stdout)
    assert out["repaired_chunks"] == {"samples": [1]}
    assert out["computed_chunks"] == {"samples": 1, "validation": 0}
    assert_identical(store, reference_store)
    status = json.loads(sts_reach("status", "--store", str(store), "--verify").stdout)
    assert status["complete"] and [r["chunks"] for r in status["groups"]["samples"]["repairs"]] == [[1]]
    assert status["groups"]["samples"]["repairs"][0]["found_by"] == "verified"
    sts_reach("report", "--store", str(store), "--out", str(tmp_path / "report"))
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "**Repaired**: damaged data found and computed again: samples chunk(s) 1 (" in md
    assert "found by reading them back)." in md


def test_a_damaged_derived_group_is_recomputed_from_the_samples_never_served(small_config, copy_of,
                                                                            reference_store):
    store = copy_of()
    target = chunk_file(store, "bounds", "x_upper", 0)
    flip_bytes(target, seed=5)
    verified = json.loads(sts_reach("status", "--store", str(store), "--verify", check=False).stdout)
    assert verified["groups"]["bounds"]["present"] is False
    assert verified["groups"]["bounds"]["damaged"][0].startswith("bounds/x_upper (")
    out = json.loads(run(small_config, store, "--verify").stdout)
    assert list(out["removed_groups"]) == ["bounds"]
    assert_identical(store, reference_store)


def test_a_damaged_root_zarr_json_is_one_line_naming_it_in_status_run_and_report(tmp_path, small_config, copy_of):
    store = copy_of()
    (store / "zarr.json").write_bytes(b"\xff\xfe{ not json")
    expected = (f"sts-reach: {store / 'zarr.json'}: damaged, not Zarr metadata (UnicodeDecodeError); it holds the "
                "store's configuration, which sts-reach cannot rebuild: restore the file from a copy, or start again "
                "with another --store")
    for args in (("status", "--store", str(store)), ("status", "--store", str(store), "--verify"),
                 ("report", "--store", str(store), "--out", str(tmp_path / "r")),
                 ("run", "--config", str(small_config), "--store", str(store), "--serial", "--no-report")):
        proc = sts_reach(*args, check=False)
        assert (proc.returncode, proc.stderr.splitlines()) == (3, [expected]), args
    (store / "zarr.json").write_text('{"zarr_format": 3, "node_type": "group", "attributes": ')
    proc = sts_reach("status", "--store", str(store), check=False)
    assert proc.returncode == 3 and "damaged, not Zarr metadata (JSONDecodeError)" in proc.stderr


@pytest.mark.parametrize("damage", ["array metadata", "array missing", "completion record metadata"])
def test_damaged_group_metadata_is_reported_and_the_group_computed_again(small_config, copy_of, reference_store,
                                                                         damage):
    store = copy_of()
    if damage == "array metadata":
        (store / "samples" / "S_x" / "zarr.json").write_bytes(b"\x00\xff garbage")
        named = "samples/S_x/zarr.json"
    elif damage == "array missing":
        shutil.rmtree(store / "samples" / "x")
        named = "samples/x (missing)"
    else:
        (store / "samples" / COMPLETION / "zarr.json").write_text("[1, 2")
        named = f"samples/{COMPLETION}/zarr.json"
    for verify in ((), ("--verify",)):
        proc = sts_reach("status", "--store", str(store), *verify, check=False)
        assert proc.returncode == 1 and proc.stderr == ""
        assert named in json.loads(proc.stdout)["groups"]["samples"]["damaged_metadata"]
    out = json.loads(run(small_config, store).stdout)
    assert named in out["removed_groups"]["samples"]
    assert out["computed_chunks"] == {"samples": 3, "validation": 0}
    assert_identical(store, reference_store)


# Kill points of the run's own writes (storage.faults), each a certain point: the run waits there until
# the test kills it. The chunk and the array of the mid-chunk point are drawn with a fixed seed.
_rng = random.Random(2028)
MID_CHUNK = f"chunk:samples:{_rng.randrange(3)}:{_rng.choice(['x', 'S_x', 'status', 'x_chunk_moments'])}"
KILL_POINTS = [MID_CHUNK, "template:validation", "template:samples", "group:reference:written",
               "group:bounds:written", "group:convergence:written", "lock:written", "lock:held"]


@pytest.mark.parametrize("point", KILL_POINTS)
def test_a_run_killed_in_the_middle_of_a_write_resumes_to_an_identical_store(tmp_path, small_config, reference_store,
                                                                             point):
    store, hold = tmp_path / "killed.zarr", tmp_path / "held"
    with held_at(point, hold, "run", "--config", str(small_config), "--store", str(store), "--serial",
                 "--no-report") as proc:
        pass
    assert proc.returncode == -signal.SIGKILL
    kind, name = point.split(":")[:2]
    # the fault happened where it was meant to, and nothing half-written stands under a real name
    if kind == "chunk":
        chunk, array = int(point.split(":")[2]), point.split(":")[3]
        assert chunk_file(store, "samples", array, chunk).exists()
        assert zarr.open_array(store / "samples" / COMPLETION / "chunk_complete", mode="r")[chunk] == 0
    elif kind == "template":
        assert (store / f"{name}.partial").is_dir() and not (store / name).exists()
    elif kind == "group":
        assert (store / f"{name}.partial" / "zarr.json").exists() and not (store / name).exists()
    elif point == "lock:written":
        assert not (store / LOCK_NAME).exists() and list(store.glob(f"{LOCK_NAME}.*"))
    else:
        assert json.loads((store / LOCK_NAME).read_text())["pid"] == proc.pid
    status = sts_reach("status", "--store", str(store), check=False)
    assert status.returncode == 1 and json.loads(status.stdout)["complete"] is False
    run(small_config, store)
    assert_identical(store, reference_store)
    assert not list(store.glob(f"{LOCK_NAME}*"))


def test_a_run_killed_while_replacing_a_group_leaves_none_half_and_resumes(tmp_path, small_config, copy_of,
                                                                          reference_store):
    """A chunk file deleted, so the rerun computes it again and replaces every derived group: killed after the
    old bounds are renamed away, before anything takes their place."""
    store, hold = copy_of(), tmp_path / "held"
    chunk_file(store, "samples", "x", 2).unlink()
    with held_at("group:bounds:swapping", hold, "run", "--config", str(small_config), "--store", str(store),
                 "--serial", "--no-report"):
        pass
    assert not (store / "bounds").exists() and list(store.glob("bounds.removed-*"))
    run(small_config, store)
    assert_identical(store, reference_store)


def test_a_run_killed_while_writing_its_report_rewrites_it_whole(tmp_path, small_config):
    store, out, hold = tmp_path / "s.zarr", tmp_path / "report", tmp_path / "held"
    with held_at("report:summary.json", hold, "run", "--config", str(small_config), "--store", str(store),
                 "--serial", "--out", str(out)):
        pass
    assert json.loads((out / "summary.json").read_text())  # whole, the file after it not written
    assert not (out / "summary.md").exists() and not list(out.glob(".*.tmp"))
    sts_reach("run", "--config", str(small_config), "--store", str(store), "--serial", "--out", str(out))
    assert (out / "summary.md").read_text().startswith("# sts-reach report")


def test_status_and_report_while_a_run_writes(tmp_path, small_config):
    store, hold = tmp_path / "s.zarr", tmp_path / "held"
    with held_at("chunk:samples:1:x", hold, "run", "--config", str(small_config), "--store", str(store),
                 "--serial", "--no-report") as proc:
        status = sts_reach("status", "--store", str(store), check=False)
        assert status.returncode == 1 and status.stderr == ""
        s = json.loads(status.stdout)
        assert s["writing"]["pid"] == proc.pid and s["groups"]["samples"]["complete"] == 1
        report = sts_reach("report", "--store", str(store), "--out", str(tmp_path / "r"), check=False)
        assert report.returncode == 3
        assert report.stderr.splitlines() == [f"sts-reach: {store}: a run (host {s['writing']['host']}, pid {proc.pid}) "
                                              "is writing this store; make the report when it has finished "
                                              "(`sts-reach status` shows how far it is)"]


@pytest.mark.parametrize("command", ["compare", "tune"])
def test_two_comparisons_or_searches_on_one_store(tmp_path, command):
    """The first holds the store's lock (a hold point); the second refuses in one line, and once the first is
    killed, the second runs and the store is whole."""
    from .design.test_compare import DESIGNS, RUN
    from .design.test_tune import SEARCH

    spec = tmp_path / "spec.toml"
    spec.write_text(RUN + DESIGNS if command == "compare" else SEARCH.replace("designs = 6", "designs = 2"))
    store, hold = tmp_path / "s.zarr", tmp_path / "held"
    args = [command, "--pool" if command == "compare" else "--search", str(spec), "--store", str(store), "--serial",
            "--no-report"]
    with held_at("lock:held", hold, *args) as first:
        second = sts_reach(*args, check=False)
        assert second.returncode == 3
        assert second.stderr.splitlines()[-1] == (f"sts-reach: {store}: another sts-reach run (host "
                                                  f"{json.loads((store / LOCK_NAME).read_text())['host']}, pid "
                                                  f"{first.pid}) is writing this store; wait for it to finish or "
                                                  "use another --store")
    sts_reach(*args)
    status = json.loads(sts_reach("status", "--store", str(store)).stdout)
    assert status["complete"] and status["kind"] == ("comparison" if command == "compare" else "search")
