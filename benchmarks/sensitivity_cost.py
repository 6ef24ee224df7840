"""What the sensitivity analysis costs: the ``sensitivity`` group reduced in a fresh `sts-reach run` process
from a finished store whose group was removed (the run then computes that group alone), against the
same command on the complete store (which computes nothing), alternately, each beside the machine check;
and each chunk's share in its integration task (its sums, in-process, one thread).

    python benchmarks/sensitivity_cost.py OUT.json --samples 500 10000 [--repeats 3]

Peak memory is the process's maximum resident set (getrusage of the finished child).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE / "benchmarks"))
from wall_clock import machine_check  # noqa: E402


PEAK = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(r.returncode)")


def _cli(*args: str, cwd: str) -> tuple[float, float, subprocess.CompletedProcess]:
    """Wall seconds and peak RSS (MB: the largest of the process and its own children) of one fresh
    `python -m workflow.cli` process, run under a wrapper of its own so that the peak is its alone."""
    env = {**os.environ, "PYTHONPATH": str(HERE)}
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", PEAK, sys.executable, "-m", "workflow.cli", *args], env=env,
                          capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - start
    if proc.returncode not in (0, 4):
        raise RuntimeError(proc.stderr[-3000:])
    return wall, int(proc.stderr.strip().splitlines()[-1]) / 1024, proc


def chunk_share(repeats: int = 7) -> dict:
    """One 50-sample chunk of the default configuration: its integration, and its summaries with and without
    the sums of the sensitivity analysis (min over ``repeats``, one thread)."""
    import numpy as np

    from sts_core import latin_hypercube
    from sts_core.bounds import sampled_bounds
    from workflow.config import RunConfig
    from workflow.run.tasks import _stacked, chunk_summaries, limit_threads, simulate

    limit_threads(1)
    config = RunConfig.from_dict(None)
    p = latin_hypercube(config.description.box, 50, 1)
    simulate(config, p[:2], True)
    out = {"integration_s": [], "summaries_s": [], "bounds_only_s": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = simulate(config, p, True)
        t1 = time.perf_counter()
        chunk_summaries(config, sol.x, sol.S_x, p, sol.status)
        t2 = time.perf_counter()
        sampled_bounds(_stacked(config, sol.x, sol.S_x, p, sol.status), axis=0, check=False)
        t3 = time.perf_counter()
        for k, v in zip(out, (t1 - t0, t2 - t1, t3 - t2)):
            out[k].append(v)
    return {k: round(min(v), 4) for k, v in out.items()}


def main(argv: list[str]) -> None:
    out = Path(argv[0])
    samples = [500]
    if "--samples" in argv:
        rest = argv[argv.index("--samples") + 1:]
        samples = [int(v) for v in rest[:next((k for k, v in enumerate(rest) if v.startswith("--")), len(rest))]]
    repeats = int(argv[argv.index("--repeats") + 1]) if "--repeats" in argv else 3
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(),
              "chunk": chunk_share(), "by_samples": {}}
    for n in samples:
        tmp = tempfile.mkdtemp(prefix=f"sens-{n}-")
        store = f"{tmp}/s.zarr"
        wall, peak, _ = _cli("run", "--samples", str(n), "--validation-samples", str(min(n, 500)), "--workers", "2",
                             "--store", store, "--no-report", cwd=tmp)
        rows = {"run_s": round(wall, 2), "with_group": [], "without_group": []}
        for _ in range(repeats):
            for kind in ("with_group", "without_group"):
                if kind == "without_group":
                    shutil.rmtree(Path(store) / "sensitivity")
                check = machine_check()
                wall, peak, proc = _cli("run", "--samples", str(n), "--validation-samples", str(min(n, 500)),
                                        "--serial", "--store", store, "--no-report", cwd=tmp)
                timings = json.loads(proc.stdout[proc.stdout.index("{"):])["timings_s"]
                rows[kind].append({"wall_s": round(wall, 3), "peak_rss_mb": round(peak, 1), "machine_check_s": check,
                                   "sensitivity_phase_s": timings.get("sensitivity analysis")})
                print(json.dumps({"samples": n, kind: rows[kind][-1]}), file=sys.stderr)
        result["by_samples"][str(n)] = rows
        shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
