"""What model files cost: deriving and compiling a new model (a fresh process with an empty numba cache,
then a second fresh process that finds it), the per-sample sensitivity integration of the generated
kernels against the hand-written pendulum plug-in (tests/sts_core/pendulum_reference.py; in-process, one
thread, min over repeats, alternately), and fresh `sts-reach run` processes of the shipped pendulum
model file — each beside the machine check.

    python benchmarks/model_files.py OUT.json [--repeats 5]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE / "benchmarks"))
from wall_clock import machine_check  # noqa: E402

MSD = textwrap.dedent((HERE / "tests" / "sts_core" / "test_modelling.py").read_text()
                      .split("MSD = textwrap.dedent('''")[1].split("''')")[0])
BUILD = ("import time, sys; t = time.perf_counter(); from workflow.config import RunConfig; t1 = time.perf_counter(); "
         "c = RunConfig.from_dict({'problem': {'model': sys.argv[1]}}); print(time.perf_counter() - t1)")


def derive_and_compile(folder: Path) -> dict:
    """Seconds to build the configuration of a new model (trace, derive, generate and compile its kernels,
    integrate the nominal) in a fresh process, the engine's own kernels in numba's cache as after an install:
    first (a coefficient no run has seen, so its kernels are new), then again (its kernels cached)."""
    model = folder / "msd.py"
    model.write_text(MSD.replace("-10 *", f"-{10 + time.time() % 1:.9f} *"))
    env = {**os.environ, "PYTHONPATH": str(HERE)}
    out = {}
    for kind in ("first", "cached"):
        check = machine_check()
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", BUILD, str(model)], env=env, capture_output=True, text=True,
                              check=True, cwd=folder)
        out[kind] = {"configuration_s": round(float(proc.stdout), 3),
                     "process_s": round(time.perf_counter() - start, 3), "machine_check_s": check}
    return out


def integration_cost(repeats: int) -> dict:
    """ms per sample of a 500-sample sensitivity integration of the pendulum, one thread: the model file's
    generated kernels against the hand-written NumPy plug-in, alternately."""
    import numpy as np

    from sts_core import integrate, latin_hypercube
    from tests.sts_core import pendulum_reference as reference
    from workflow.config import RunConfig
    from workflow.run.tasks import limit_threads

    limit_threads(1)
    model = RunConfig.from_dict({"problem": {"system": "pendulum"}}).description
    hand = reference.problem()
    P = latin_hypercube(model.box, 500, 2018)
    for d in (model, hand):
        integrate(d.system, P[:2], d.t_eval, sensitivities=True)
    times = {"model file": [], "hand-written": []}
    for _ in range(repeats):
        for name, d in (("model file", model), ("hand-written", hand)):
            start = time.perf_counter()
            sol = integrate(d.system, P, d.t_eval, sensitivities=True)
            times[name].append(time.perf_counter() - start)
            assert np.all(sol.status == 0)
    return {name: {"ms_per_sample": round(1000 * min(v) / len(P), 4), "all_s": [round(x, 4) for x in v]}
            for name, v in times.items()}


def default_runs(repeats: int) -> list[dict]:
    """Fresh `sts-reach run --config sts_core/systems/models/pendulum.toml --workers 2` processes (500 + 500)."""
    config = HERE / "sts_core" / "systems" / "models" / "pendulum.toml"
    env = {**os.environ, "PYTHONPATH": str(HERE)}
    rows = []
    for k in range(repeats + 1):  # the first fills numba's cache for this tree: kept apart
        check = machine_check()
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "workflow.cli", "run", "--config", str(config), "--store",
                                   f"{tmp}/p.zarr", "--out", f"{tmp}/report", "--workers", "2"], env=env,
                                  capture_output=True, text=True, cwd=tmp)
            wall = time.perf_counter() - start
        rows.append({"warm_up": k == 0, "wall_s": round(wall, 2), "machine_check_s": check,
                     "exit_status": proc.returncode, "phases_s": json.loads(proc.stdout)["timings_s"]})
        print(json.dumps(rows[-1]), file=sys.stderr)
    return rows


def main(argv: list[str]) -> None:
    out = Path(argv[0])
    repeats = int(argv[argv.index("--repeats") + 1]) if "--repeats" in argv else 5
    sys.path.insert(0, str(HERE))
    with tempfile.TemporaryDirectory() as folder:
        result = {"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpus": os.cpu_count(),
                  "pendulum_model_lines": len((HERE / "sts_core/systems/models/pendulum.py").read_text().splitlines()),
                  "derive_and_compile": derive_and_compile(Path(folder)), "integration": integration_cost(repeats),
                  "default_runs": default_runs(repeats)}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
