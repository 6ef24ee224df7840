"""Milliseconds of `storage.store.Store.write_chunk` for one chunk of P_b (the default configuration: 50
samples with their S_x, the chunk's sensitivity bounds and its completion record), for several checkouts
measured alternately, each beside the machine check (`workflow.bench.machine_check` of this script's tree).

    python benchmarks/write_chunk.py OUT.json NAME=CHECKOUT [NAME=CHECKOUT ...] [--repeats 3] [--writes 40]

Each measurement is a fresh process of that checkout: it makes the store's templates in a temporary folder,
integrates chunk 0 once, then writes that chunk's data ``--writes`` times, in turn into each chunk of the group.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from wall_clock import machine_check  # this folder is the script's first on sys.path

MEASURE = """
import json, sys, tempfile, time
import numpy as np
from storage.store import Store
from workflow.config import RunConfig
from workflow.run.pipeline import open_store, prepare_store
from workflow.run.tasks import run_chunk

config = RunConfig.from_file(None)
folder = tempfile.mkdtemp()
store = open_store(config, f"{folder}/s.zarr")
for _ in prepare_store(config, store):
    pass
caught = {}
write = Store.write_chunk
Store.write_chunk = lambda self, group, chunk, data: caught.update(data=data)
run_chunk(str(store.path), config.to_json(), "samples", 0)
Store.write_chunk = write
n_chunks = int(store.group_attrs("samples")["n_chunks"])
seconds = []
for k in range(int(sys.argv[1])):
    start = time.perf_counter()
    store.write_chunk("samples", k % n_chunks, caught["data"])
    seconds.append(time.perf_counter() - start)
print(json.dumps({"median_ms": round(1000 * float(np.median(seconds)), 1), "min_ms": round(1000 * min(seconds), 1),
                  "writes": len(seconds), "chunk_MB": round(sum(v.nbytes for v in caught["data"].values()) / 1e6, 2)}))
"""


def _measure(checkout: Path, writes: int) -> dict:
    check = machine_check()
    proc = subprocess.run([sys.executable, "-c", MEASURE, str(writes)], env={**os.environ, "PYTHONPATH": str(checkout)},
                          capture_output=True, text=True, check=True, cwd="/")
    return {**json.loads(proc.stdout.strip().splitlines()[-1]), "machine_check_s": check}


def main(argv: list[str]) -> None:
    options = {"--repeats": 3, "--writes": 40}
    for name in options:
        if name in argv:
            k = argv.index(name)
            options[name] = int(argv[k + 1])
            del argv[k:k + 2]
    out, trees = Path(argv[0]), dict(a.split("=", 1) for a in argv[1:])
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(), "runs": []}
    for k in range(options["--repeats"]):
        for name, tree in trees.items():
            result["runs"].append({"checkout": name, "repeat": k, **_measure(Path(tree), options["--writes"])})
            print(json.dumps(result["runs"][-1]), file=sys.stderr)
    out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
