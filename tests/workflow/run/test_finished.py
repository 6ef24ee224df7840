"""A finished store's rerun (workflow.run.finished, issue 37): no cluster, nothing computed or drawn, the same answer;
and every reason to do more (a report file gone, a chunk gone, other requirements, --verify) still does it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zarr

from ..conftest import TINY, sts_reach


def _mtimes(folder: Path) -> dict[str, int]:
    return {f.name: f.stat().st_mtime_ns for f in folder.iterdir() if f.is_file()}


def _verdicts(proc) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith("sts-reach: ")]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A tiny run with its report, serial: (config, store, report folder, the first run)."""
    folder = tmp_path_factory.mktemp("finished")
    (folder / "tiny.toml").write_text(TINY)
    args = ("--config", str(folder / "tiny.toml"), "--store", str(folder / "s.zarr"), "--out", str(folder / "report"))
    first = sts_reach("run", *args, "--serial")
    return args, folder / "s.zarr", folder / "report", first


def test_a_finished_store_is_answered_from_the_store_without_a_cluster_or_a_drawing(finished):
    args, store, report, first = finished
    before = _mtimes(report)
    again = sts_reach("run", *args)  # a local cluster unless the store answers
    assert "nothing to compute or draw" in again.stderr
    assert "dask:" not in again.stderr  # no cluster started
    assert _mtimes(report) == before  # nothing redrawn
    assert again.returncode == first.returncode and _verdicts(again) == _verdicts(first)
    record = json.loads(again.stdout)
    assert record["computed_chunks"] == {"samples": 0, "validation": 0}
    # the report's timings: every stage, each derived group's own read from it
    timings = json.loads((report / "summary.json").read_text())["timings"]
    assert {"reference", "integrations", "over-approximation", "convergence in N", "sensitivity analysis",
            "requirements"} <= set(timings)
    assert record["vertices"] == json.loads(first.stdout[first.stdout.index("{"):])["vertices"]


def test_what_a_finished_store_lacks_is_still_found_and_done(finished):
    args, store, report, first = finished
    (report / "states.png").unlink()
    redrawn = sts_reach("run", *args, "--serial")
    assert "nothing to compute or draw" not in redrawn.stderr and (report / "states.png").is_file()
    assert "integrations: 0 of" in redrawn.stderr  # the report only
    assert "nothing to compute or draw" in sts_reach("run", *args).stderr  # its stamp written again

    arr = zarr.open_array(store / "samples" / "x", mode="r")
    (store / "samples" / "x" / arr.metadata.encode_chunk_key((0, 0, 0))).unlink()
    repaired = sts_reach("run", *args, "--serial")
    assert json.loads(repaired.stdout[repaired.stdout.index("{"):])["computed_chunks"]["samples"] == 1
    assert _verdicts(repaired) == _verdicts(first)

    verified = sts_reach("run", *args, "--serial", "--verify")
    assert "nothing to compute or draw" not in verified.stderr and "integrations: 0 of" in verified.stderr

    more = Path(args[1]).with_name("more.toml")
    more.write_text(Path(args[1]).read_text() + '\n[[requirement]]\nname = "theta3 under 2 rad"\nsignal = "theta3"\n'
                    'upper = 2.0\n')
    asked = sts_reach("run", "--config", str(more), *args[2:], "--serial")
    assert "asks other requirements than the store answers" in asked.stderr
    answered = json.loads(zarr.open_group(store / "requirements", mode="r").attrs["requirements"])
    assert "theta3 under 2 rad" in [r["name"] for r in answered]
    assert "nothing to compute or draw" in sts_reach("run", "--config", str(more), *args[2:]).stderr
