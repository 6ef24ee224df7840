"""The files a report writes, each whole or not at all, and its figures as PNG bytes (the run's report,
a comparison's and a search's: :mod:`workflow.report`, :mod:`workflow.design.compare_report`,
:mod:`workflow.design.tune_report`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the run's fast answer (workflow.run.finished) writes a file and draws nothing: no matplotlib
    from matplotlib.figure import Figure

DPI = 110


def write_file(path: Path, data: bytes | str) -> Path:
    """A report file written whole or not at all (under a temporary name, then renamed): a run killed while
    writing it leaves the previous file, never half of one."""
    from storage.faults import hold_point

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if isinstance(data, str):
        tmp.write_text(data, encoding="utf-8")
    else:
        tmp.write_bytes(data)
    os.replace(tmp, path)
    hold_point(f"report:{path.name}")
    return path


def png_bytes(fig: Figure, dpi: int = DPI) -> bytes:
    """The figure drawn as a PNG file's bytes."""
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=dpi, format="png")
    return buffer.getvalue()
