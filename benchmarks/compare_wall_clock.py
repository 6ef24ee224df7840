"""Wall clock of a fresh `sts-reach compare` process over a pool, against the same designs run one
after the other as fresh `sts-reach run` processes (each with its design's configuration), in the
same session, with the machine check (`workflow.bench.machine_check`) before each part.

    PYTHONPATH=. python benchmarks/compare_wall_clock.py OUT.json [--pool FILE] [--workers 2] [--no-sequential]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wall_clock import machine_check  # this folder is the script's first on sys.path


def toml(data: dict) -> str:
    """A run configuration (sections of scalars, strings, lists, inline tables) as TOML."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(float(v)) if isinstance(v, float) else str(v)

    return "\n".join(f"[{s}]\n" + "\n".join(f"{k} = {value(v)}" for k, v in table.items()) + "\n"
                     for s, table in data.items())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--pool", default=None)
    ap.add_argument("--workers", default="2")
    ap.add_argument("--no-sequential", action="store_true")
    args = ap.parse_args()
    from workflow.pool import load_pool

    pool = load_pool(args.pool)
    result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(),
              "pool": args.pool or "default", "designs": list(pool.names), "workers": int(args.workers)}
    with tempfile.TemporaryDirectory() as tmp:
        result["machine_check_s"] = [machine_check()]
        cmd = [sys.executable, "-m", "workflow.cli", "compare", "--store", f"{tmp}/c.zarr", "--out", f"{tmp}/rep",
               "--workers", args.workers] + (["--pool", args.pool] if args.pool else [])
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        result["compare"] = {"wall_s": round(time.perf_counter() - start, 2), "exit_status": proc.returncode}
        try:
            out = json.loads(proc.stdout)
            result["compare"].update(phases_s=out["timings_s"], designs={
                n: {k: d.get(k) for k in ("status", "reason", "seconds", "task_seconds", "timings")}
                for n, d in out["designs"].items()})
        except ValueError:
            result["compare"]["stderr_tail"] = proc.stderr[-3000:]
        result["summary_md"] = Path(f"{tmp}/rep/summary.md").read_text() if Path(f"{tmp}/rep/summary.md").exists() else None
        print(json.dumps(result["compare"].get("phases_s")), result["compare"]["wall_s"], file=sys.stderr)
        if not args.no_sequential:
            result["machine_check_s"].append(machine_check())
            runs = []
            for d in pool.designs:
                if d.config is None:
                    continue
                cfg = Path(tmp) / f"{d.key}.toml"
                cfg.write_text(toml(d.config.data))
                start = time.perf_counter()
                p = subprocess.run([sys.executable, "-m", "workflow.cli", "run", "--config", str(cfg), "--store",
                                    f"{tmp}/{d.key}.zarr", "--out", f"{tmp}/{d.key}-rep", "--workers", args.workers],
                                   capture_output=True, text=True, cwd=tmp)
                runs.append({"design": d.name, "wall_s": round(time.perf_counter() - start, 2),
                             "exit_status": p.returncode})
                print(json.dumps(runs[-1]), file=sys.stderr)
            result["sequential"] = {"runs": runs, "wall_s": round(sum(r["wall_s"] for r in runs), 2)}
            result["machine_check_s"].append(machine_check())
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
