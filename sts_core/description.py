"""The problem description: everything above the engine derives from it (the store's schema and
shapes, the x/y/u slices, the labels of the report, the claims table).

A description is a parametric closed loop ẋ = φ(t, x, p), x(t0) = x0 (`eq:system generic`, a
:class:`~sts_core.system.ParametricSystem` with its Jacobians), a parameter box, a time grid, and
two static maps with their sensitivities (`eq:static system y`, `eq:sensitivity y`, `eq:static
system u`, `eq:sensitivity u reduced`):

    y = ζ(x, p),   S^y = ∂ζ/∂x S^x + ∂ζ/∂p;      u = K(t, x, p),   S^u = ∂K/∂x S^x + ∂K/∂p,

evaluated on the time grid for a batch: x (k, T, n_x), S^x (k, T, n_x, n_p), p (k, n_p). A system
plugs in by building one (``sts_core.systems``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .parameters import ParameterBox
from .system import ParametricSystem

OutputMap = Callable[[np.ndarray, np.ndarray], np.ndarray]
SensitivityMap = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Components:
    """Names, units and long names of one kind of component; ``labels`` (TeX allowed) and a display
    ``scale`` with its ``display_units`` for figures (e.g. radians stored, degrees drawn)."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    long_names: tuple[str, ...]
    labels: tuple[str, ...] | None = None
    scale: tuple[float, ...] | None = None
    display_units: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(set(self.names)) != n:
            raise ValueError(f"names: must be distinct, got {self.names}")
        for key in ("units", "long_names", "labels", "scale", "display_units"):
            value = getattr(self, key)
            if value is not None and len(value) != n:
                raise ValueError(f"{key}: expected {n} entries (one per name of {self.names}), got {len(value)}")

    def __len__(self) -> int:
        return len(self.names)

    def label(self, k: int) -> str:
        return self.labels[k] if self.labels else self.names[k]

    def display(self, k: int) -> tuple[float, str]:
        """(scale, unit) to draw component k."""
        return (self.scale[k] if self.scale else 1.0,
                self.display_units[k] if self.display_units else self.units[k])


@dataclass(frozen=True, eq=False)
class ProblemDescription:
    """A reachability problem: see the module docstring. ``reference`` holds the lines drawn as the
    nominal (x_hat (T, n_x), y_hat (T, n_y), u_hat (T, n_u)); ``extra_reference`` further arrays of
    the reference group, name → (dims, values, units, long_name); ``claims`` a callable giving the
    plug-in's headline claims from the final bounds (see :mod:`sts_core.systems.sts.claims`);
    ``requirements`` the system's own requirements, as specifications (:mod:`sts_core.requirements`)."""

    name: str
    title: str
    parameters: Components
    states: Components
    outputs: Components
    inputs: Components
    box: ParameterBox
    t_eval: np.ndarray
    system: ParametricSystem
    output_map: OutputMap
    output_sensitivity: SensitivityMap
    input_map: OutputMap
    input_sensitivity: SensitivityMap
    reference: Mapping[str, np.ndarray]
    extra_reference: Mapping[str, tuple[tuple[str, ...], np.ndarray, str, str]] = field(default_factory=dict)
    claims: Callable[..., list] | None = None
    requirements: tuple[Mapping[str, Any], ...] = ()
    rtol: float = 1e-8
    atol: float = 1e-10

    def __post_init__(self) -> None:
        t = np.asarray(self.t_eval, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError("t_eval: need a strictly increasing grid of at least 2 finite times")
        if tuple(self.box.names) != self.parameters.names:
            raise ValueError(f"box: its parameter names {tuple(self.box.names)} differ from {self.parameters.names}")
        if (self.system.n_x, self.system.n_p) != (len(self.states), len(self.parameters)):
            raise ValueError(f"system: n_x = {self.system.n_x}, n_p = {self.system.n_p}, but the description "
                             f"names {len(self.states)} states and {len(self.parameters)} parameters")
        T = t.size
        for key, n in (("x_hat", len(self.states)), ("y_hat", len(self.outputs)), ("u_hat", len(self.inputs))):
            if key not in self.reference or np.shape(self.reference[key]) != (T, n):
                raise ValueError(f"reference.{key}: expected shape ({T}, {n}), got "
                                 f"{np.shape(self.reference.get(key))}")

    @property
    def sizes(self) -> dict[str, int]:
        return {"param": len(self.parameters), "state": len(self.states), "output": len(self.outputs),
                "input": len(self.inputs), "time": len(self.t_eval)}

    @property
    def slices(self) -> dict[str, slice]:
        """Where x, y and u sit in the stacked values [x, y, u] (…, n_x + n_y + n_u)."""
        n_x, n_y = len(self.states), len(self.outputs)
        return {"x": slice(0, n_x), "y": slice(n_x, n_x + n_y), "u": slice(n_x + n_y, n_x + n_y + len(self.inputs))}

    @property
    def components(self) -> dict[str, Components]:
        """x, y, u (and p) → their components; the dimension of each is ``DIMS``."""
        return {"x": self.states, "y": self.outputs, "u": self.inputs, "p": self.parameters}

    @property
    def stacked_names(self) -> tuple[str, ...]:
        return (*self.states.names, *self.outputs.names, *self.inputs.names)

    def values(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """[x, ζ(x, p), K(t, x, p)] along the last axis, (k, T, n_x + n_y + n_u): what Proposition 1 bounds."""
        return np.concatenate([x, self.output_map(x, p), self.input_map(x, p)], axis=-1)

    def stacked_sensitivities(self, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """[S^x; S^y; S^u] along the output axis, (k, T, n_x + n_y + n_u, n_p)."""
        return np.concatenate([S_x, self.output_sensitivity(x, S_x, p), self.input_sensitivity(x, S_x, p)], axis=-2)

    def describe(self) -> dict[str, Any]:
        """Names and units, JSON-ready (for the store's attributes and the report)."""
        return {"name": self.name, "title": self.title,
                **{kind: dict(zip(c.names, c.units)) for kind, c in
                   (("parameters", self.parameters), ("states", self.states), ("outputs", self.outputs),
                    ("inputs", self.inputs))}}


SYMBOLS = (("x", "state"), ("y", "output"), ("u", "input"))  # the bounded quantities and their dimensions
DIMS = {**dict(SYMBOLS), "p": "param"}
