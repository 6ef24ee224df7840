"""The command line as a user meets it (issue 6): progress in a log, refusals of impossible counts,
missing or unwritable folders and unreachable schedulers in one line naming the culprit (never a
traceback), and every exit status in --help. Each case runs the real command (a process)."""

import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from .conftest import CACHE_PROBE, sts_reach

# 12 chunks of samples and 4 of validation: one "integrations" phase of 16 tasks
PROGRESS = """
[sampling]
samples = 24
chunk_size = 2
validation_samples = 8
simulation_chunk_size = 2
corners = false

[falsification]
enabled = false
"""


def _one_line(proc, status: int) -> str:
    """The single stderr line of a refused command, after checking its status and that no traceback came."""
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == status, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_progress_in_a_pipe_is_one_line_per_tenth_of_each_phase(tmp_path):
    config = tmp_path / "progress.toml"
    config.write_text(PROGRESS)
    proc = sts_reach("run", "--config", str(config), "--store", str(tmp_path / "p.zarr"), "--workers", "2",
                     "--no-report")  # capture_output: stderr is a pipe, not a terminal
    assert "\r" not in proc.stderr
    phases: list[list[tuple[int, int]]] = []
    labels: list[str] = []
    for line in proc.stderr.splitlines():
        m = re.fullmatch(r"(.+): (\d+)/(\d+) tasks( \((\d+) %\))?", line)
        if not m:
            continue
        k, n = int(m[2]), int(m[3])
        if k == 0:  # a phase starts
            phases.append([])
            labels.append(m[1])
        assert labels and m[1] == labels[-1], line
        phases[-1].append((k, n))
    assert "integrations" in labels, proc.stderr
    for label, lines in zip(labels, phases):
        n = lines[0][1]
        assert len(lines) <= 11, (label, lines)  # the start, then at most one per tenth
        assert [k for k, _ in lines] == sorted({k for k, _ in lines}) and lines[-1] == (n, n), (label, lines)
    integrations = phases[labels.index("integrations")]
    assert integrations[0][1] == 16 and len(integrations) == 11  # the cap is what limits it here


COUNTS = [
    (["run", "--workers", "0"], "sts-reach run: --workers must be positive, got 0"),
    (["run", "--workers", "-2"], "sts-reach run: --workers must be positive, got -2"),
    (["run", "--samples", "0", "--serial"], "sts-reach run: --samples must be positive, got 0"),
    (["run", "--samples", "-5", "--serial"], "sts-reach run: --samples must be positive, got -5"),
    (["run", "--validation-samples", "-1", "--serial"], "sts-reach run: --validation-samples must be non-negative, got -1"),
    (["bench", "--workers", "0"], "sts-reach bench: --workers must be positive, got 0"),
    (["bench", "--workers", "-1"], "sts-reach bench: --workers must be positive, got -1"),
    (["bench", "--samples", "0"], "sts-reach bench: --samples must be positive, got 0"),
    (["bench", "--validation-samples", "-1"], "sts-reach bench: --validation-samples must be non-negative, got -1"),
    (["bench", "--accuracy-samples", "-1"], "sts-reach bench: --accuracy-samples must be non-negative, got -1"),
    (["bench", "--accuracy-samples", "1"], "sts-reach bench: --accuracy-samples must be 0 (skip) or at least 2: the "
                                           "bounds of one sample have no width"),
]


@pytest.mark.parametrize("args, line", COUNTS, ids=[" ".join(a) for a, _ in COUNTS])
def test_impossible_counts_are_refused_naming_the_option(tmp_path, args, line):
    store = tmp_path / "s.zarr"
    proc = sts_reach(*args, *(["--store", str(store)] if args[0] == "run" else []), check=False)
    assert _one_line(proc, 2) == line
    assert not store.exists()


def test_a_count_the_configuration_refuses_names_its_key(tmp_path, tiny_config):
    proc = sts_reach("run", "--config", str(tiny_config), "--store", str(tmp_path / "s.zarr"), "--samples", "1",
                     "--serial", check=False)
    assert _one_line(proc, 2) == "sts-reach: configuration error: sampling.samples: must be at least 2, got 1"
    proc = sts_reach("bench", "--samples", "1", "--accuracy-samples", "0", check=False)
    assert _one_line(proc, 2) == "sts-reach bench: configuration error: sampling.samples: must be at least 2, got 1"


CONFIG_MISTAKES = [  # (the file's bytes, the line after "sts-reach: configuration error: ")
    (b"[sampling]\nsamples = 4\n\xff\xfe\n", "{path}: not a UTF-8 text file (a configuration is TOML)"),
    (b"[sampling\nsamples = 4\n", "{path}: not valid TOML (Expected ']' at the end of a table declaration (at line 1, "
                                   "column 10))"),
    (b'[sampling]\nsamples = "many"\n', "sampling.samples: expected a number, got 'many'"),
    (b"[sampling]\nsamples = 4.5\n", "sampling.samples: expected a whole number, got 4.5"),
    (b"[sampling]\nsampels = 4\n", "sampling.sampels: unknown key (known here: chunk_size, corners, samples, seed, "
                                    "simulation_chunk_size, validation_samples, validation_seed)"),
    (b"[integration]\nrtol = -1\n", "integration.rtol: must be positive, got -1"),
    (b'[problem]\nsystem = "nope"\n', "problem.system: unknown system 'nope' (known: pendulum, sts, three_link; or give "
                                       "problem.model, a model file)"),
    (b'[problem]\nmodel = "missing.py"\n', "problem.model: {path.parent}/missing.py: cannot read the model file (No such file or "
                                            "directory)"),
]


@pytest.mark.parametrize("text, line", CONFIG_MISTAKES, ids=[t[:24].decode("latin-1") for t, _ in CONFIG_MISTAKES])
def test_a_bad_configuration_file_is_one_line_naming_the_file_or_key(tmp_path, text, line):
    path = tmp_path / "c.toml"
    path.write_bytes(text)
    store = tmp_path / "never.zarr"
    proc = sts_reach("run", "--config", str(path), "--store", str(store), "--serial", check=False)
    assert _one_line(proc, 2) == "sts-reach: configuration error: " + line.format(path=path)
    assert not store.exists()


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder this process cannot write in: a read-only one, or (as root, who writes anywhere) /sys."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, Path("/sys")):
        try:
            tempfile.TemporaryFile(dir=candidate).close()
        except OSError:
            return candidate
    pytest.skip("no folder here refuses this user's writes")


def test_missing_or_unwritable_folders_are_refused_naming_them(tmp_path, tiny_config):
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    missing = tmp_path / "missing"
    cases = [
        (["--store", str(missing / "s.zarr")], f"--store {missing}/s.zarr: the folder {missing} does not exist"),
        (["--store", str(a_file / "s.zarr")], f"--store {a_file}/s.zarr: {a_file} is not a folder"),
        (["--store", str(tmp_path / "s.zarr"), "--out", str(missing / "report")],
         f"--out {missing}/report: the folder {missing} does not exist"),
        (["--store", str(tmp_path / "s.zarr"), "--out", str(a_file)], f"--out {a_file}: exists and is not a folder"),
    ]
    ro = _unwritable_folder(tmp_path)
    cases += [(["--store", str(ro / "s.zarr")], f"--store {ro}/s.zarr: cannot write in {ro} (Permission denied)"),
              (["--store", str(tmp_path / "s.zarr"), "--out", str(ro / "report")],
               f"--out {ro}/report: cannot write in {ro} (Permission denied)")]
    for args, line in cases:
        proc = sts_reach("run", "--config", str(tiny_config), "--serial", *args, check=False)
        assert _one_line(proc, 2) == f"sts-reach run: {line}", args
    assert not (tmp_path / "s.zarr").exists()  # refused before any work

    proc = sts_reach("run", "--config", str(tmp_path / "none.toml"), "--serial", "--store", str(tmp_path / "s.zarr"),
                     check=False)
    assert _one_line(proc, 2) == (f"sts-reach: configuration error: {tmp_path}/none.toml: cannot read the "
                                  "configuration (No such file or directory)")
    for args, line in [(["--store-dir", str(missing)], f"--store-dir {missing}: no such folder"),
                       (["--store-dir", str(a_file)], f"--store-dir {a_file}: not a folder")]:
        proc = sts_reach("bench", *args, check=False)
        assert _one_line(proc, 2) == f"sts-reach bench: {line}"


def test_status_and_report_of_a_missing_store_say_so_in_one_line(tmp_path):
    store = tmp_path / "nothing.zarr"
    proc = sts_reach("status", "--store", str(store), check=False)
    assert _one_line(proc, 2) == f"sts-reach: {store}: no sts-reach store here"
    proc = sts_reach("report", "--store", str(store), "--out", str(tmp_path / "report"), check=False)
    assert _one_line(proc, 2) == f"sts-reach: {store}: no sts-reach store here"
    assert not (tmp_path / "report").exists()
    proc = sts_reach("report", "--store", str(store), "--out", str(tmp_path / "missing" / "report"), check=False)
    assert _one_line(proc, 2) == (f"sts-reach report: --out {tmp_path}/missing/report: the folder "
                                  f"{tmp_path}/missing does not exist")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once closed


def test_an_unreachable_scheduler_is_one_line_within_10_s(tmp_path, tiny_config):
    store = tmp_path / "s.zarr"
    address = f"tcp://127.0.0.1:{_closed_port()}"
    start = time.monotonic()
    proc = sts_reach("run", "--config", str(tiny_config), "--store", str(store), "--scheduler", address, check=False)
    elapsed = time.monotonic() - start
    assert _one_line(proc, 2) == (f"sts-reach run: cannot reach the Dask scheduler at {address} within 10 s "
                                  "(connection refused)")
    assert elapsed < 10, elapsed

    # a port that accepts the connection and never answers (distributed alone would wait for ever)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        start = time.monotonic()
        proc = sts_reach("run", "--config", str(tiny_config), "--store", str(store), "--scheduler", address,
                         check=False)
        elapsed = time.monotonic() - start
    assert _one_line(proc, 2) == (f"sts-reach run: cannot reach the Dask scheduler at {address} within 10 s "
                                  "(no Dask scheduler answered there)")
    assert elapsed < 12, elapsed  # 10 s from the command's start, plus the interpreter's start and exit

    proc = sts_reach("run", "--config", str(tiny_config), "--store", str(store), "--scheduler", "localhost",
                     check=False)
    assert _one_line(proc, 2) == ("sts-reach run: --scheduler localhost: not a scheduler address (missing port "
                                  "number in address 'localhost'); e.g. tcp://host:8786")
    assert not store.exists()


def test_help_lists_every_exit_status():
    from workflow.cli import EXIT_STATUS

    codes = re.findall(r"^  (\d)  ", EXIT_STATUS, flags=re.M)
    assert codes == ["0", "1", "2", "3", "4", "5", "6", "7"]  # 6, 7: a requirement violated, undecided
    for command in ([], ["run"], ["status"], ["report"], ["compare"], ["compile"], ["bench"]):
        out = sts_reach(*command, "--help").stdout
        assert "exit status:" in out and all(re.search(rf"^  {c}  \S", out, flags=re.M) for c in codes), command


def test_compile_fills_numbas_cache_so_that_a_run_process_compiles_nothing(tmp_path):
    """`sts-reach compile` (what `make install` runs) into an empty numba cache; then a worker's task in a new
    process finds every kernel of the compiled integration and of the checks there: cache hits, no misses."""
    import json
    import subprocess
    import sys

    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {"NUMBA_CACHE_DIR": str(cache)}
    out = json.loads(sts_reach("compile", env=env).stdout)
    assert out["system"] == "sts" and out["numba_cache_dir"] == str(cache)
    assert set(out["seconds"]) == {"configuration", "step loop", "checks", "schedule", "simulation callback",
                                   "sensitivity callback", "in-process batch"}
    assert any(cache.rglob("*.nbi"))
    proc = subprocess.run([sys.executable, "-c", CACHE_PROBE], env={**os.environ, **env}, capture_output=True,
                          text=True, check=True, cwd=tmp_path)
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {"hits": 3, "misses": 0}

