"""A model file's `compare` and `tune` as a user runs them: the pendulum's shipped pool and search
(`sts_core/systems/models/pendulum_pool.toml`, `pendulum_search.toml`), each a fresh process on an empty store
with the machine check (`workflow.bench.machine_check`) before it; the wall clock, each design's scores and
ranks by the over-approximation and by the Monte Carlo hull, and their Spearman ρ.

    PYTHONPATH=. python benchmarks/model_pools.py OUT.json [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wall_clock import machine_check  # this folder is the script's first on sys.path

MODELS = Path(__file__).resolve().parents[1] / "sts_core" / "systems" / "models"


def _command(args: list[str], tmp: str) -> dict:
    check = machine_check()
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "workflow.cli", *args, "--out", f"{tmp}/rep"], capture_output=True,
                          text=True, cwd=tmp)
    row = {"command": " ".join(args), "wall_s": round(time.perf_counter() - start, 2), "machine_check_s": check,
           "exit_status": proc.returncode}
    if proc.returncode != 0:
        return {**row, "stderr_tail": proc.stderr[-3000:]}
    report = json.loads(Path(f"{tmp}/rep/summary.json").read_text())
    row["spearman"] = report.get("spearman")
    row["ranking"] = [{k: r.get(k) for k in ("design", "score", "rank", "mc_rank", "confirmed", "epsilon", "metrics")}
                      for r in report["designs"]]
    if "search" in report:
        row["search"] = {k: report["search"].get(k) for k in ("best", "stages", "screen_spearman_on_confirmed")}
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--workers", default="2")
    a = ap.parse_args()
    rows = []
    for args in (["compare", "--pool", str(MODELS / "pendulum_pool.toml")],
                 ["tune", "--search", str(MODELS / "pendulum_search.toml")]):
        with tempfile.TemporaryDirectory() as tmp:
            rows.append(_command([*args, "--store", f"{tmp}/s.zarr", "--workers", a.workers], tmp))
            print(json.dumps({k: rows[-1][k] for k in ("command", "wall_s", "machine_check_s", "exit_status")}))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    Path(a.out).write_text(json.dumps({"commit": commit, "date": time.strftime("%Y-%m-%d %H:%M"), "runs": rows},
                                      indent=1) + "\n")


if __name__ == "__main__":
    main()
