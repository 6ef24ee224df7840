"""The report: the numbers (:mod:`.summary`, computed once from a store's groups with the engine's
functions), the figures (:mod:`.figures`, one function per figure, each returning a Figure), and the
written report (:mod:`.report`: ``summary.md``, ``summary.json`` and the PNGs, each file whole or not at
all through :mod:`.files`).

``run_report`` and ``write_report`` are loaded on first use, so that a worker importing the
numbers does not import the writer.
"""

from importlib import import_module

_EXPORTS = {"run_report": "report", "write_report": "report"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'workflow.report' has no attribute {name!r}")
