"""Wall clock of the first `sts-reach run` after `pip install WHEEL` into a fresh environment, for several
wheels measured alternately, each beside the machine check (`workflow.bench.machine_check` of this script's
tree), as a user installs and runs: no NUMBA_CACHE_DIR, the environment's own site-packages.

    python benchmarks/first_run_after_install.py OUT.json NAME=WHEEL [NAME=WHEEL ...] [--repeats 2] [-- RUN ARGS]

Before each run the wheel is installed again over a removed copy (numba's cache files beside the sources
deleted, then the wheel's own restored), so every run is the first after an install. One virtual
environment per wheel, its dependencies installed once from the registry.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from wall_clock import machine_check, run_record, split_args  # noqa: E402

PACKAGES = ("sts_core", "storage", "workflow")


def _env(venv: Path) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("PYTHON") and k not in {"VIRTUAL_ENV", "NUMBA_CACHE_DIR"}}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", VIRTUAL_ENV=str(venv), PYTHONNOUSERSITE="1")
    return env


def _fresh_install(venv: Path, wheel: Path) -> None:
    site = next((venv / "lib").glob("python3*/site-packages"))
    for pkg in PACKAGES:
        for f in (site / pkg).rglob("*.nb[ic]"):
            f.unlink()
    subprocess.run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", "--force-reinstall", "--no-deps",
                    wheel], check=True, env=_env(venv), capture_output=True)


def main(argv: list[str]) -> None:
    argv, run_args, repeats = split_args(argv)
    out, wheels = Path(argv[0]), dict(a.split("=", 1) for a in argv[1:])
    results: dict = {name: {"wheel": Path(w).name, "runs": []} for name, w in wheels.items()}
    with tempfile.TemporaryDirectory() as tmp:
        venvs = {}
        for name, wheel in wheels.items():
            venv = Path(tmp) / f"venv-{name}"
            subprocess.run([sys.executable, "-m", "venv", venv], check=True)
            subprocess.run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", wheel], check=True,
                           env=_env(venv), capture_output=True)
            venvs[name] = venv
        order = list(wheels)
        for r in range(repeats):
            for name in (order if r % 2 == 0 else order[::-1]):
                _fresh_install(venvs[name], Path(wheels[name]))
                check = machine_check()
                with tempfile.TemporaryDirectory() as work:
                    start = time.perf_counter()
                    proc = subprocess.run(["sts-reach", "run", *run_args], cwd=work, env=_env(venvs[name]),
                                          capture_output=True, text=True)
                    wall = time.perf_counter() - start
                record = run_record(proc, wall, check)
                results[name]["runs"].append(record)
                print(name, record["wall_s"], check, proc.returncode, flush=True)
    out.write_text(json.dumps({"command": ["sts-reach", "run", *run_args], "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
