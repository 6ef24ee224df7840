import fcntl
import json
import os
from collections.abc import Callable
from pathlib import Path

import pytest

from sts_core.systems.sts import paper_problem


@pytest.fixture(scope="session")
def problem():
    """The paper's configuration, built once per test session (~1.5 s)."""
    return paper_problem()


def shared_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], object]) -> tuple[Path, object]:
    """``build(folder)`` once per test session, however many pytest-xdist workers ask for it: the first to ask
    builds it in ``folder`` (under the session's temporary root, which every worker shares) while holding a
    file lock, and records ``build``'s JSON-able result; the others wait on the lock and read that result.
    (folder, the result). What is built is read-only to its users: a test that changes it works on a copy."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # popen-gwN's parent: this session's
    folder, done = root / f"shared-{name}", root / f"shared-{name}.json"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if folder.exists():  # a build that failed in another worker: start again
                import shutil

                shutil.rmtree(folder)
            folder.mkdir()
            done.write_text(json.dumps(build(folder)))
    return folder, json.loads(done.read_text())
