"""The one build step beyond pyproject.toml: a wheel carries the numba kernels of the paper's
configuration compiled, in numba's own cache beside their sources (``__pycache__/*.nbi``, ``*.nbc``),
so that the first ``sts-reach run`` after ``pip install`` compiles nothing on the machine that built
the wheel (numba keys each entry by the source's hash, its own version and the CPU; elsewhere the
first run compiles, as without). An editable install skips it (``make install`` runs
``sts-reach compile``); ``STS_REACH_NO_KERNELS=1`` builds a wheel without. The build needs the run's
dependencies (``[build-system] requires``, kept equal to ``[project] dependencies`` by a test): pip's isolated
build environment reaches the compile through ``PYTHONPATH`` (a ``sitecustomize`` of pip's), which is kept. A
compile that fails stops the build with one line naming the cause and the switch, since pip shows a
successful build's output only with ``-v``."""

import os
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


def _without_kernels() -> bool:
    """STS_REACH_NO_KERNELS: 1 builds without the kernels, 0 or unset with them; anything else is refused."""
    value = os.environ.get("STS_REACH_NO_KERNELS", "")
    if value not in ("", "0", "1"):
        raise SystemExit(f"STS_REACH_NO_KERNELS: expected 1 (a wheel without compiled kernels) or 0, got {value!r}")
    return value == "1"


class BuildWithKernels(build_py):
    def run(self) -> None:
        without = _without_kernels()  # a bad value refused before anything is built
        super().run()
        if getattr(self, "editable_mode", False) or without:
            return
        lib = os.path.abspath(self.build_lib)
        for stale in Path(lib).rglob("*.nb[ic]"):  # a previous build's kernels: this build compiles its own
            stale.unlink()
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        outer = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]  # pip's build environment
        env.update(PYTHONPATH=os.pathsep.join([lib, *outer]), PYTHONDONTWRITEBYTECODE="1")  # numba's cache, no .pyc
        proc = subprocess.run([sys.executable, "-m", "workflow.cli", "compile"], cwd=lib, env=env,
                              capture_output=True, text=True)
        if proc.returncode:
            last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise SystemExit(f"sts-reach: the kernels could not be compiled into the wheel (`sts-reach compile`: "
                             f"{last}); STS_REACH_NO_KERNELS=1 builds it without them (the first run then compiles)")


setup(cmdclass={"build_py": BuildWithKernels})
