"""A non-editable install, as a user gets it: the wheel of this checkout in a new virtual environment,
run from another folder. (The other tests use the editable install, which reads the checkout.)"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import xarray as xr

from .conftest import CACHE_PROBE, TINY

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("sts_core", "storage", "workflow")
# not part of a fresh clone: a stale build/ would put files into the wheel that the configuration does not
SKIP = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
                              ".hypothesis", "*.zarr", "sts-reach-report")
# a short horizon on a coarse grid: the smallest run that still has every group and the report
CONFIG = TINY + """
[motion]
tf = 1.0
dt = 0.05
"""


def _run(cmd, *, cwd, env=None, timeout=900) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc


def _clean_env(venv: Path) -> dict:
    """The caller's environment (the registry's settings stay) without anything that points Python at the
    checkout or at another environment; the new environment's bin first on PATH."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("PYTHON") and k not in {"VIRTUAL_ENV", "CONDA_PREFIX", "__PYVENV_LAUNCHER__"}}
    path = [p for p in os.environ.get("PATH", "").split(os.pathsep)
            if p and not Path(p).resolve().is_relative_to(REPO)]
    env.update(PATH=os.pathsep.join([str(venv / "bin"), *path]), VIRTUAL_ENV=str(venv), PYTHONNOUSERSITE="1")
    return env


def test_the_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    """``pip install .`` as a user types it, in a new virtual environment without the dependencies: pip's default
    isolated build compiles the kernels into the wheel (the build environment's packages reach the compile)."""
    src, venv, user = (tmp_path / name for name in ("src", "venv", "user"))
    shutil.copytree(REPO, src, ignore=SKIP)
    _run([sys.executable, "-m", "venv", venv], cwd=tmp_path)  # no system site packages
    env = _clean_env(venv)
    python, cli = venv / "bin" / "python", venv / "bin" / "sts-reach"
    # --no-compile: a third of the time (imports compile what they use); the build's requirements and the
    # dependencies come from the registry, through pip's cache after the first run
    _run([python, "-m", "pip", "install", "--quiet", "--no-compile", src], cwd=tmp_path, env=env)
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path,
                     env=env).stdout.strip())

    # every file of the packages is installed: the data that the code reads through importlib.resources
    # (workflow/data/defaults.toml, sts_core/systems/sts/data/sts.toml and *.npz, the shipped model files and their
    # configurations) as well as the modules
    installed = {f.relative_to(site).as_posix() for pkg in PACKAGES for f in (site / pkg).rglob("*") if f.is_file()}
    in_tree = {f.relative_to(src).as_posix() for pkg in PACKAGES for f in (src / pkg).rglob("*")
               if f.is_file() and "__pycache__" not in f.parts}
    assert {"workflow/data/defaults.toml", "sts_core/systems/sts/data/sts.toml",
            "sts_core/systems/sts/data/authors_reachdata.npz", "sts_core/systems/models/pendulum.py",
            "sts_core/systems/models/pendulum.toml"} <= in_tree
    assert not in_tree - installed, f"not installed: {sorted(in_tree - installed)}"
    # and the paper's numba kernels compiled (setup.py), in numba's cache beside their sources
    assert any(n.startswith("sts_core/__pycache__/sensitivity._each_serial-") and n.endswith(".nbi")
               for n in installed)

    user.mkdir()
    where = json.loads(_run([python, "-c", "import json, sts_core, storage, workflow; "
                             "print(json.dumps([m.__file__ for m in (sts_core, storage, workflow)]))"],
                            cwd=user, env=env).stdout)
    for path in map(Path, where):
        assert path.resolve().is_relative_to(venv.resolve()) and not path.resolve().is_relative_to(REPO), path

    assert "run" in _run([cli, "--help"], cwd=user, env=env).stdout
    # the first process after the install loads every kernel of a worker's task from the wheel: none compiles
    own_cache = {k: v for k, v in env.items() if k != "NUMBA_CACHE_DIR"}
    probe = _run([python, "-c", CACHE_PROBE], cwd=user, env=own_cache)
    assert json.loads(probe.stdout.strip().splitlines()[-1]) == {"hits": 3, "misses": 0}

    (user / "small.toml").write_text(CONFIG)
    proc = _run(["sts-reach", "run", "--config", "small.toml", "--store", "store.zarr", "--serial", "--out", "report"],
                cwd=user, env=env)  # found on PATH, as a user types it
    record = json.loads(proc.stdout)
    assert record["failed_samples"] == 0 and record["computed_chunks"] == {"samples": 1, "validation": 1}

    store = user / "store.zarr"
    for group in ("reference", "samples", "bounds"):
        ds = xr.open_zarr(store, group=group, consolidated=False)
        assert ds.data_vars, group
    assert xr.open_zarr(store, group="samples", consolidated=False).S_x.shape == (4, 21, 6, 12)
    summary = json.loads((user / "report" / "summary.json").read_text())
    assert summary["containment"]["x"]["n_samples"] == 4
    assert (user / "report" / "summary.md").is_file()

    # a user's own model file, outside the repository, from the installed wheel (its kernels generated there)
    from ..sts_core.test_modelling import MSD

    (user / "msd.py").write_text(MSD)
    proc = _run(["sts-reach", "run", "--model", "msd.py", "--samples", "20", "--validation-samples", "20", "--store",
                 "msd.zarr", "--serial", "--out", "msd-report"], cwd=user, env=env)
    assert json.loads(proc.stdout)["computed_chunks"] == {"samples": 1, "validation": 1, "corners": 1}
    assert json.loads((user / "msd-report" / "summary.json").read_text())["system"] == "msd"


def test_the_build_requires_the_runs_own_dependencies():
    """The wheel's build compiles the kernels (setup.py), so it needs every package the run imports, at the pins
    the run is installed with: [build-system] requires is setuptools plus [project] dependencies, entry by entry."""
    import tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    requires, dependencies = meta["build-system"]["requires"], meta["project"]["dependencies"]
    assert [r for r in requires if not r.startswith("setuptools")] == dependencies


def test_a_build_whose_kernels_fail_to_compile_stops_with_a_line_pip_shows(tmp_path):
    """The compile in the wheel's build fails (here: a build environment with setuptools and none of the run's
    packages): the build stops, and pip, without -v, shows the line that names the cause and the switch."""
    src, venv = tmp_path / "src", tmp_path / "venv"
    shutil.copytree(REPO, src, ignore=SKIP)
    _run([sys.executable, "-m", "venv", venv], cwd=tmp_path)
    env = _clean_env(venv)
    python = venv / "bin" / "python"
    _run([python, "-m", "pip", "install", "--quiet", "setuptools>=77"], cwd=tmp_path, env=env)
    proc = subprocess.run([python, "-m", "pip", "install", "--no-deps", "--no-build-isolation", str(src)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode != 0
    assert ("sts-reach: the kernels could not be compiled into the wheel (`sts-reach compile`: "
            "ModuleNotFoundError: No module named 'numpy'); STS_REACH_NO_KERNELS=1 builds it without them "
            "(the first run then compiles)") in proc.stdout + proc.stderr


def test_a_bad_no_kernels_value_refuses_the_build_in_one_line(tmp_path):
    """STS_REACH_NO_KERNELS=yes: the wheel's build stops before anything is built, the variable and its value
    named (1 and 0 are what it takes)."""
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=SKIP)
    env = {**os.environ, "STS_REACH_NO_KERNELS": "yes"}
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w",
                           str(tmp_path / "wheels"), str(src)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode != 0 and not list((tmp_path / "wheels").glob("*.whl"))
    assert "STS_REACH_NO_KERNELS: expected 1 (a wheel without compiled kernels) or 0, got 'yes'" in proc.stdout + proc.stderr
