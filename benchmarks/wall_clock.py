"""Wall clock of fresh `sts-reach run` processes, as a user runs them, for several checkouts measured
alternately in the same session, each run beside the machine check (`workflow.bench.machine_check` of
this script's tree: a pinned SciPy workload with no sts-reach code in it), so that figures from
different hours compare as ratios.

    python benchmarks/wall_clock.py OUT.json NAME=CHECKOUT [NAME=CHECKOUT ...] [--repeats 2] [--empty-cache]
        [-- RUN ARGS]

Each CHECKOUT is a source tree importable with PYTHONPATH (this environment's dependencies), with a
numba cache of its own that starts empty: the first run of each is the first run after an install
(every kernel compiles), recorded apart as ``warm_up``; the others are warm. With ``--empty-cache``
every run starts from an empty numba cache (the first run after ``pip install`` alone, without
``sts-reach compile``), and there is no ``warm_up``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]  # the machine check is this tree's pinned workload, whatever is measured
CHECK = "from workflow.bench import machine_check; print(machine_check())"


def machine_check() -> float:
    """The machine check of this script's tree, in a fresh process (the other benchmark scripts import it)."""
    return float(subprocess.run([sys.executable, "-c", CHECK], env={**os.environ, "PYTHONPATH": str(HERE)},
                                capture_output=True, text=True, check=True).stdout)


def _run(checkout: Path, args: list[str], cache: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout), "NUMBA_CACHE_DIR": cache}
    check = machine_check()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        # cwd outside every checkout: `python -m` puts the working directory first on sys.path
        proc = subprocess.run([sys.executable, "-m", "workflow.cli", "run", "--store", f"{tmp}/s.zarr",
                               "--out", f"{tmp}/report", *args], env=env, capture_output=True, text=True, cwd=tmp)
        wall = time.perf_counter() - start
    return run_record(proc, wall, check)


def run_record(proc: subprocess.CompletedProcess, wall: float, check: float) -> dict:
    """One run as recorded: wall clock, machine check, exit status, and the run's phases (or its stderr's end)."""
    record = {"wall_s": round(wall, 2), "machine_check_s": check, "exit_status": proc.returncode}
    try:
        record["phases_s"] = json.loads(proc.stdout)["timings_s"]
    except (ValueError, KeyError):
        record["stderr_tail"] = proc.stderr[-1500:]
    return record


def split_args(argv: list[str]) -> tuple[list[str], list[str], int]:
    """(this script's arguments, the run's arguments after ``--``, ``--repeats``; 2 by default)."""
    run_args = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else list(argv)
    repeats = 2
    if "--repeats" in argv:
        k = argv.index("--repeats")
        repeats = int(argv[k + 1])
        del argv[k:k + 2]
    return argv, run_args, repeats


def main(argv: list[str]) -> None:
    argv, run_args, repeats = split_args(argv)
    empty = "--empty-cache" in argv
    if empty:
        argv.remove("--empty-cache")
    out, trees = Path(argv[0]), dict(a.split("=", 1) for a in argv[1:])
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "run_args": run_args,
              "cpus": os.cpu_count(), "empty_cache": empty, "warm_up": {}, "runs": []}
    caches = {name: tempfile.mkdtemp(prefix=f"numba-{name}-") for name in trees}
    if not empty:
        for name, tree in trees.items():  # an empty numba cache: the first run after an install
            result["warm_up"][name] = _run(Path(tree), run_args, caches[name])
    for k in range(repeats):
        for name, tree in trees.items():
            cache = tempfile.mkdtemp(prefix=f"numba-{name}-{k}-") if empty else caches[name]
            result["runs"].append({"checkout": name, "repeat": k, **_run(Path(tree), run_args, cache)})
            print(json.dumps(result["runs"][-1]), file=sys.stderr)
    out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
