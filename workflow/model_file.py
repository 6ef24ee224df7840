"""Model files: ``[problem] model = "FILE"`` (or ``sts-reach run --model FILE``), a plain Python module of
equations (``sts_core.modelling``).

The configuration carries the file's text, so that a worker, or ``sts-reach report`` months later, needs
no copy of the file; the store's identity carries the model's (a hash of its equations and
declarations), so a store made with other equations is refused. The generated numba kernels are kept,
keyed by that identity, in numba's cache folder (``NUMBA_CACHE_DIR``) or the system's temporary one, so
that a model compiles once per machine.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
from functools import lru_cache
from pathlib import Path
from types import ModuleType
from typing import Any, Mapping

from sts_core.description import ProblemDescription
from sts_core.modelling import (Declarations, Equations, ModelError, declarations, kernel_source, model_description,
                                trace, traced)
from sts_core.modelling.equations import trace_open_loop


class ModelFileError(ValueError):
    """A model file that cannot be used: one line naming the file, and the key where it can."""


def read(path: str | Path, base: Path | None = None) -> dict[str, str]:
    """{"file": its absolute path, "source": its text} of the model file at ``path`` (relative to ``base``)."""
    p = Path(path).expanduser()
    p = p if p.is_absolute() or base is None else base / p
    try:
        source = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ModelFileError(f"{p}: not a UTF-8 text file (a model file is a Python module)") from None
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read the model file ({exc.strerror})") from None
    return {"file": str(p.resolve()), "source": source}


@lru_cache(maxsize=16)
def declarations_of(source: str, file: str, overrides_json: str = "{}") -> Declarations:
    """The declarations of a model file's text (``overrides_json``: the configuration's [model] section as
    canonical JSON), its code run once per process."""
    import json

    namespace: dict[str, Any] = {"__name__": "sts_reach_model", "__file__": file}
    try:
        code = compile(source, file, "exec")
    except SyntaxError as exc:
        raise ModelFileError(f"{file}:{exc.lineno}: not valid Python ({exc.msg})") from None
    try:
        exec(code, namespace)  # the user's model: code by design, run as the user's own
    except Exception as exc:
        line = _line_in(exc, file)
        raise ModelFileError(f"{file}{f':{line}' if line else ''}: running the model file raised "
                             f"{type(exc).__name__}: {exc}") from None
    try:
        return declarations(namespace, Path(file).stem, json.loads(overrides_json))
    except ModelError as exc:
        raise _error(exc, file) from None


def _error(exc: ModelError, file: str) -> ModelFileError:
    """A configuration's [model] section is named as such, the file otherwise."""
    return ModelFileError(str(exc) if str(exc).startswith("model.") else f"{file}: {exc}")


@lru_cache(maxsize=16)
def equations(source: str, file: str, overrides_json: str = "{}") -> Equations:
    """The traced equations of a model file's text with the configuration's [model] section (its LQR designed
    when it asks for one), once per process."""
    try:
        return traced(declarations_of(source, file, overrides_json))
    except ModelError as exc:
        raise _error(exc, file) from None


@lru_cache(maxsize=16)
def identity(source: str, file: str) -> str:
    """The model's identity (:attr:`sts_core.modelling.Equations.identity`): of its equations and declarations,
    without designing its LQR (the designed gain is a function of them)."""
    decl = declarations_of(source, file)
    try:
        return (trace_open_loop(decl) if decl.lqr is not None else trace(decl)).identity
    except ModelError as exc:
        raise _error(exc, file) from None


def _line_in(exc: BaseException, file: str) -> int | None:
    tb, line = exc.__traceback__, None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == file:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def cache_folder() -> Path:
    """Where generated kernels are kept: numba's cache folder when set, else the system's temporary one."""
    root = os.environ.get("NUMBA_CACHE_DIR") or tempfile.gettempdir()
    return Path(root) / f"sts-reach-models-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


@lru_cache(maxsize=16)
def kernels(eq: Equations) -> ModuleType:
    """The model's numba kernels (:func:`sts_core.modelling.kernel_source`), written once per structure (a
    new name, then renamed: a reader never sees half a file) and imported: the models that differ only in their
    numbers (the box, the signals, the design variables) share them."""
    name = f"sts_reach_model_{eq.structure}"
    folder = cache_folder()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.py"
    source = kernel_source(eq)
    if not path.exists() or path.read_text(encoding="utf-8") != source:
        tmp = folder / f"{name}.{os.getpid()}.tmp"
        tmp.write_text(source, encoding="utf-8")
        os.replace(tmp, path)
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[name] = module
    return module


def description(model: Mapping[str, str], overrides: Mapping[str, Any], rtol: float, atol: float,
                compiled: bool = True) -> ProblemDescription:
    """The problem description of the configuration's model ({"file", "source"}) with its [model]
    overrides; the numba kernels unless not ``compiled``."""
    import json

    eq = equations(model["source"], model["file"], json.dumps(dict(overrides), sort_keys=True))
    try:
        return model_description(eq, kernels(eq) if compiled else None, rtol=rtol, atol=atol)
    except ValueError as exc:
        raise ModelFileError(f"{model['file']}: {exc}") from None
