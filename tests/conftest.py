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


# How `make test` spreads the suite over its workers (-n 2 --dist loadgroup --no-loadscope-reorder):
# a test that uses a module fixture of its file runs on the worker of that file's other such tests (the
# fixture built once), the tests of the default run together (the run built on one worker while the other
# works on); every other test goes to whichever worker is free. The work goes out heaviest first (the
# test-seconds of each file, -n 2 on a 2-core machine, December 2026), so that no long file starts last.
HEAVIEST_FIRST = (
    "tests/workflow/test_install.py",  # a wheel built and installed into a new environment (~130 s)
    "tests/workflow/design/test_tune.py",
    "default-run",
    "tests/workflow/design/test_compare.py",
    "tests/workflow/test_model_designs.py",
    "tests/workflow/test_repair.py",
    "tests/workflow/test_faults.py",
    "tests/workflow/run/test_requirements.py",
    "tests/workflow/test_cli.py",
    "tests/workflow/test_model_files.py",
    "tests/workflow/run/test_trust.py",
    "tests/workflow/run/test_sensitivity.py",
    "tests/workflow/test_conformance.py",
    "tests/workflow/run/test_run.py",
    "tests/workflow/run/test_finished.py",
    "tests/workflow/run/test_executors.py",
)


def _group(item: pytest.Item) -> str | None:
    info = getattr(item, "_fixtureinfo", None)
    defs = [d for ds in (info.name2fixturedefs.values() if info else ()) for d in ds]
    if any(d.scope in ("module", "class", "package") for d in defs):
        return item.nodeid.split("::")[0]  # its file's module fixtures: one worker
    if "default_run" in item.fixturenames:
        return "default-run"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: k for k, name in enumerate(HEAVIEST_FIRST)}
    for item in items:
        group = _group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        item.stash[_RANK] = rank.get(group, rank.get(item.nodeid.split("::")[0], len(rank)))
    items.sort(key=lambda item: item.stash[_RANK])  # stable: each file's tests in their order


_RANK = pytest.StashKey[int]()
