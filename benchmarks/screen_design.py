"""What one screened design of a search costs (`sts-reach tune`'s screen: 50 samples, no validation set, no
corners, no refinement, no convergence or sensitivity analysis), for several checkouts measured alternately,
each in a fresh process on one thread beside the machine check: 8 designs of random diagonal Q, R, S scalings
(log-uniform in [0.1, 10], seeded), each analysed by the checkout's own `analyse_design` (a search's task).

    python benchmarks/screen_design.py OUT.json NAME=CHECKOUT [NAME=CHECKOUT ...] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from wall_clock import machine_check  # this folder is the script's first on sys.path

MEASURE = r"""
import json, tempfile, time
import numpy as np
from workflow.config import RunConfig
try:
    from workflow.design.compare import analyse_design
except ImportError:  # before the layout by capability
    from workflow.tasks import analyse_design
try:
    from workflow.run.tasks import load_config
except ImportError:
    from workflow.tasks import load_config

gain = RunConfig.from_dict({}).description.system.gain
rng = np.random.default_rng(5)
configs = []
for _ in range(9):
    lqr = {W: (np.diag(np.diag(np.asarray(M, dtype=float))) * 10 ** rng.uniform(-1, 1, len(M))[:, None]).tolist()
           for W, M in (("Q", gain.Q), ("R", gain.R), ("S", gain.S))}
    configs.append(RunConfig.from_dict({
        "lqr": lqr, "sampling": {"samples": 50, "chunk_size": 50, "validation_samples": 0, "corners": False},
        "falsification": {"enabled": False}, "trust": {"convergence": False}, "sensitivity": {"enabled": False}}
    ).to_json())
tmp = tempfile.mkdtemp()
analyse_design(f"{tmp}/warm.zarr", configs[0])  # the kernels loaded, the first design's imports paid
seconds, timings = [], []
for i, c in enumerate(configs[1:]):
    load_config.cache_clear()
    start = time.perf_counter()
    out = analyse_design(f"{tmp}/d{i}.zarr", c)
    seconds.append(round(time.perf_counter() - start, 3))
    assert out["status"] == "analysed", out
    timings.append(out.get("timings", {}))
print(json.dumps({"seconds": seconds, "total_s": round(sum(seconds), 3), "timings": timings}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("trees", nargs="+", help="NAME=CHECKOUT")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    trees = dict(t.split("=", 1) for t in args.trees)
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(), "runs": []}
    for repeat in range(args.repeats):
        for name, tree in trees.items():
            env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
            check = machine_check()
            proc = subprocess.run([sys.executable, "-c", MEASURE], env=env, capture_output=True, text=True)
            row = {"checkout": name, "tree": tree, "repeat": repeat, "machine_check_s": check}
            try:
                row.update(json.loads(proc.stdout.strip().splitlines()[-1]))
            except (ValueError, IndexError):
                row["stderr_tail"] = proc.stderr[-2000:]
            result["runs"].append(row)
            print(json.dumps({k: row.get(k) for k in ("checkout", "repeat", "machine_check_s", "total_s")}),
                  file=sys.stderr)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
        f.write("\n")


if __name__ == "__main__":
    main()
