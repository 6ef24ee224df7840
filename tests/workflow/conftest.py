import os
import subprocess
import sys
from pathlib import Path

import pytest

from ..conftest import shared_once

SMALL = """
[sampling]
samples = 24
chunk_size = 8
validation_samples = 16
simulation_chunk_size = 8
corners = false

[falsification]
enabled = false
"""


@pytest.fixture
def small_config(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


# The smallest run that still has every group and a report: one chunk of 4 samples, 4 validation
# samples, no corners, no falsification; the paper's time grid (0:0.01:3.5).
# a worker's first task in a new process (the one-thread compiled integration with and without sensitivities,
# then the checks' passes): how many of its kernels numba loaded from its cache and how many it compiled
CACHE_PROBE = """
import json, numba
from sts_core.sensitivity import _each_serial
from workflow.config import RunConfig
from workflow.run.tasks import limit_threads, simulate
config = RunConfig.from_file(None)
limit_threads(1)
d = config.description
for sens in (False, True):
    simulate(config, d.box.nominal[None], sensitivities=sens)
from sts_core.validation import _accumulate, _scan, containment, witnesses
V = config.description.values(simulate(config, d.box.nominal[None], sensitivities=False).x, d.box.nominal[None])
witnesses(V, V[0] - 1, V[0] + 1)
containment(V, V[0] - 1, V[0] + 1)
stats = [k.stats for k in (_each_serial, _scan, _accumulate)]
print(json.dumps({"hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats)}))
"""

TINY = """
[sampling]
samples = 4
chunk_size = 4
validation_samples = 4
simulation_chunk_size = 4
corners = false

[falsification]
enabled = false
"""


@pytest.fixture
def tiny_config(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


ANSWERED = (0, 6, 7)  # a finished run: done, or a requirement violated (6) or undecided (7), tested on their own


def sts_reach(*args: str, env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    """The command line in a real process (``python -m workflow.cli`` of this checkout; the installed
    wheel's ``sts-reach`` is tested in test_install.py). ``check``: the command finished (:data:`ANSWERED`: the
    paper's own requirement on θ1(tf) is violated, exit 6, in most STS runs)."""
    full_env = {**os.environ, **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "workflow.cli", *args], capture_output=True, text=True,
                          env=full_env, timeout=900)
    if check and proc.returncode not in ANSWERED:
        raise AssertionError(f"sts-reach {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-4000:]}")
    return proc


def _completed(proc: subprocess.CompletedProcess) -> dict:
    return {"args": proc.args, "returncode": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr}


@pytest.fixture(scope="session")
def default_run(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """`sts-reach run` as a user first runs it: no configuration (the paper's 500 + 500 samples, the corners,
    the refinement), a local cluster of 2 workers, the report; (store, report folder, the process). Run once per
    session (the first worker that asks; tests/conftest.py: shared_once); its users only read it."""
    def build(folder: Path) -> dict:
        return _completed(sts_reach("run", "--workers", "2", "--store", str(folder / "sts-reach.zarr"),
                                    "--out", str(folder / "sts-reach-report")))

    folder, proc = shared_once(tmp_path_factory, "default-run", build)
    return folder / "sts-reach.zarr", folder / "sts-reach-report", subprocess.CompletedProcess(**proc)


@pytest.fixture(scope="session")
def reference_store(tmp_path_factory) -> Path:
    """An uninterrupted serial run of the small configuration (SMALL, no report): what every faulty or repaired
    run must equal. Run once per session (tests/conftest.py: shared_once); a test that changes it copies it."""
    def build(folder: Path) -> None:
        config = folder / "small.toml"
        config.write_text(SMALL)
        sts_reach("run", "--config", str(config), "--store", str(folder / "ref.zarr"), "--serial", "--no-report")

    folder, _ = shared_once(tmp_path_factory, "reference", build)
    return folder / "ref.zarr"
