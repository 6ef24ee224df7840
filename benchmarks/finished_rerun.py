"""Wall clock of `sts-reach run` on a store it has finished (workflow.run.finished), against the full path on the
same store (the report's stamp removed: the cluster, the reference, the checks and the report, as every rerun
took before), alternately, each run beside the machine check.

    python benchmarks/finished_rerun.py OUT.json [--repeats 3] [-- RUN ARGS]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wall_clock import machine_check  # noqa: E402 (this folder's script)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("run_args", nargs="*")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "workflow.cli", "run", "--store", f"{tmp}/s.zarr", "--out", f"{tmp}/report",
               *args.run_args]
        first = subprocess.run(cmd, capture_output=True, text=True)
        for _ in range(args.repeats):
            for mode in ("full", "finished"):
                if mode == "full":
                    (Path(tmp) / "report" / ".sts-reach-report.json").unlink()
                check = machine_check()
                start = time.perf_counter()
                proc = subprocess.run(cmd, capture_output=True, text=True)
                wall = time.perf_counter() - start
                rows.append({"mode": mode, "wall_s": round(wall, 2), "machine_check_s": check,
                             "wall_over_machine_check": round(wall / check, 2), "exit_status": proc.returncode,
                             "answered_from_store": "nothing to compute or draw" in proc.stderr})
    Path(args.out).write_text(json.dumps({"first_exit_status": first.returncode, "run_args": args.run_args,
                                          "rows": rows}, indent=1) + "\n")
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
