"""The layout (issue 36): no import circles among the project's modules, counting every import, at the top of a
module or inside a function (a lazy import hides a circle from Python, not from a reader)."""

from __future__ import annotations

import ast
from pathlib import Path

from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sts_core", "storage", "workflow", "deploy")


def import_graph() -> dict[str, set[str]]:
    """Module → the project's modules it imports (a package's ``__init__`` as the package)."""
    files = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets |= {f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names}
        # a module importing its own package's __init__ (for a sibling) is not a circle through it
        graph[name] = {t for t in targets if t in files and t != name and not name.startswith(t + ".")}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module."""
    names = sorted(graph)
    index = {n: k for k, n in enumerate(names)}
    rows = [index[a] for a in names for b in graph[a]]
    cols = [index[b] for a in names for b in graph[a]]
    n, labels = connected_components(csr_matrix(([1] * len(rows), (rows, cols)), shape=(len(names),) * 2),
                                     directed=True, connection="strong")
    groups = [[names[k] for k in range(len(names)) if labels[k] == c] for c in range(n)]
    return [g for g in groups if len(g) > 1]


def test_no_module_imports_itself_through_others():
    graph = import_graph()
    assert {"workflow.run.pipeline", "workflow.run.tasks", "workflow.report", "sts_core.systems.sts.lqr"} <= set(graph)
    assert "workflow.run.tasks" in graph["workflow.run.pipeline"]  # the graph sees imports at all
    assert circles(graph) == []


def test_a_circle_is_seen():
    graph = import_graph()
    graph["workflow.run.tasks"] = graph["workflow.run.tasks"] | {"workflow.run.pipeline"}  # the circle this layout removed
    assert any({"workflow.run.pipeline", "workflow.run.tasks"} <= set(c) for c in circles(graph))


def test_the_architecture_page_names_modules_that_exist():
    """docs/architecture.md's table names each stage's modules: a module moved or renamed without the page fails."""
    import re

    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`((?:sts_core|storage|workflow)(?:\.\w+)+)", text))
    assert {"workflow.run.pipeline", "workflow.report.summary", "storage.schema"} <= named
    graph = import_graph()
    missing = sorted(n for n in named if n not in graph)
    assert missing == []
    # every module of workflow's subpackages is on the page
    for package in ("workflow.run", "workflow.report", "workflow.design"):
        members = {m.rpartition(".")[2] for m in graph if m.startswith(package + ".")}
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(package.split(".")[1] + "/"))
        assert {m for m in members if m not in line} == set(), package
