"""How long a mistake takes to be refused: `sts-reach compare` of a three-link pool with two mistakes in a design
and `sts-reach tune` of a search with two unknown variables (the cases of tests/workflow/test_model_designs.py),
each a fresh process, with the machine check (`workflow.bench.machine_check`) before each; wall clock and the
lines printed.

    PYTHONPATH=. python benchmarks/refusals.py OUT.json [--repeats 3]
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

MODEL = Path(__file__).resolve().parents[1] / "sts_core" / "systems" / "models" / "three_link.py"
RUN = 'sampling = { samples = 30, validation_samples = 30 }\n'
POOL = f'''[run]
problem = {{ model = "{MODEL}" }}
{RUN}
[[design]]
name = "nominal"

[[design]]
name = "bad"
R_scale = 50.0
KP = 3.0
'''
SEARCH = f'''[run]
problem = {{ model = "{MODEL}" }}
{RUN}
[space]
KP = [5.0, 80.0]
KD = [1.0, 16.0]
'''


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "pool.toml").write_text(POOL)
        (Path(tmp) / "search.toml").write_text(SEARCH)
        for _ in range(a.repeats):
            for args in (["compare", "--pool", "pool.toml"], ["tune", "--search", "search.toml"]):
                check = machine_check()
                start = time.perf_counter()
                proc = subprocess.run([sys.executable, "-m", "workflow.cli", *args, "--store", "s.zarr"], cwd=tmp,
                                      capture_output=True, text=True)
                rows.append({"command": " ".join(args), "wall_s": round(time.perf_counter() - start, 2),
                             "machine_check_s": check, "exit_status": proc.returncode,
                             "stderr": proc.stderr.splitlines(), "store_created": (Path(tmp) / "s.zarr").exists()})
                print(json.dumps({k: rows[-1][k] for k in ("command", "wall_s", "machine_check_s", "exit_status")}))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    Path(a.out).write_text(json.dumps({"commit": commit, "date": time.strftime("%Y-%m-%d %H:%M"), "runs": rows},
                                      indent=1) + "\n")


if __name__ == "__main__":
    main()
