"""What a model file declares: its names and units, the parameter box, x0, the time grid, tabulated
signals, and its three functions; each mistake a :class:`ModelError` naming the key."""

from __future__ import annotations

import keyword
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from ..description import Components
from ..parameters import ParameterBox


class ModelError(ValueError):
    """A mistake in a model (a declaration, an equation): "key: why"."""


@dataclass(frozen=True, eq=False)
class Signal:
    """A tabulated signal of t: values (len(t), *shape) on the increasing grid t, linearly interpolated."""

    name: str
    t: np.ndarray
    values: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return self.values.shape[1:]

    @property
    def width(self) -> int:
        return int(np.prod(self.shape, dtype=int))


@dataclass(frozen=True, eq=False)
class Declarations:
    """A model's declarations, validated (:func:`declarations`)."""

    name: str
    title: str
    states: Components
    parameters: Components
    inputs: Components
    outputs: Components
    box: ParameterBox
    x0: np.ndarray
    t_eval: np.ndarray
    signals: tuple[Signal, ...]
    control: Callable
    dynamics: Callable
    output: Callable
    requirements: tuple[Mapping[str, Any], ...] = ()

    def describe(self) -> dict[str, Any]:
        """Everything declared but the functions and the requirements, JSON-ready (a part of the model's
        identity: requirements are questions asked of the results, not a part of them)."""
        return {"name": self.name, "title": self.title,
                **{kind: {"names": list(c.names), "units": list(c.units), "long_names": list(c.long_names)}
                   for kind, c in (("states", self.states), ("parameters", self.parameters),
                                   ("inputs", self.inputs), ("outputs", self.outputs))},
                "box": self.box.to_dict(), "x0": self.x0.tolist(), "t_eval": [float(self.t_eval[0]),
                                                                              float(self.t_eval[-1]), len(self.t_eval)],
                "signals": {s.name: {"t": s.t.tolist(), "values": s.values.tolist()} for s in self.signals}}


REQUIRED = ("states", "parameters", "inputs", "outputs", "x0", "time", "control", "dynamics", "output")
OPTIONAL = ("title", "long_names", "display", "signals", "requirements")


def _names(value: Any, key: str) -> dict[str, str]:
    """A declaration name → unit, in order (at least one)."""
    if not isinstance(value, Mapping) or not value:
        raise ModelError(f"{key}: expected a dict of at least one name -> unit, got {value!r}")
    out = {}
    for name, unit in value.items():
        _identifier(name, key)
        if not isinstance(unit, str):
            raise ModelError(f"{key}.{name}: the unit must be a string, got {unit!r}")
        out[name] = unit
    return out


def _identifier(name: Any, key: str) -> None:
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) or name.startswith("_"):
        raise ModelError(f"{key}: {name!r} is not a usable name (a Python identifier, not a keyword, no leading _)")


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ModelError(f"{key}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ModelError(f"{key}: must be finite, got {value!r}")
    return float(value)


def _components(names: dict[str, str], long_names: Mapping, display: Mapping, kind: str) -> Components:
    scale = tuple(float(display[n][1]) if n in display else 1.0 for n in names)
    units = tuple(display[n][0] if n in display else names[n] for n in names)
    return Components(tuple(names), tuple(names.values()), tuple(str(long_names.get(n, n)) for n in names),
                      scale=scale if any(n in display for n in names) else None,
                      display_units=units if any(n in display for n in names) else None)


def _parameters(value: Any, overrides: Mapping) -> tuple[dict[str, str], ParameterBox]:
    if not isinstance(value, Mapping) or not value:
        raise ModelError(f"parameters: expected a dict of at least one name -> (nominal, lower, upper, unit), "
                         f"got {value!r}")
    if not isinstance(overrides, Mapping):
        raise ModelError(f"model.parameters: expected a table of name = [nominal, lower, upper], got {overrides!r}")
    unknown = sorted(set(overrides) - set(value))
    if unknown:
        raise ModelError(f"model.parameters.{unknown[0]}: not a parameter of the model (its parameters: "
                         f"{', '.join(value)})")
    units, rows = {}, []
    for name, spec in value.items():
        _identifier(name, "parameters")
        key = f"{'model.' if name in overrides else ''}parameters.{name}"
        if not isinstance(spec, (tuple, list)) or len(spec) not in (3, 4):
            raise ModelError(f"{key}: expected (nominal, lower, upper, unit), got {spec!r}")
        if name in overrides:  # a configuration's box for this parameter: (nominal, lower, upper)
            over = overrides[name]
            if not isinstance(over, (tuple, list)) or len(over) != 3:
                raise ModelError(f"{key}: expected [nominal, lower, upper] in the configuration, got {over!r}")
            spec = (*over, *spec[3:])
        nominal, lower, upper = (_number(v, f"{key}.{part}") for v, part in zip(spec[:3], ("nominal", "lower", "upper")))
        unit = spec[3] if len(spec) == 4 else "1"
        if not isinstance(unit, str):
            raise ModelError(f"{key}: the unit must be a string, got {unit!r}")
        if lower > upper:
            raise ModelError(f"{key}: lower {lower:g} is greater than upper {upper:g}")
        if not lower <= nominal <= upper:
            raise ModelError(f"{key}: nominal {nominal:g} lies outside its box [{lower:g}, {upper:g}]")
        units[name] = unit
        rows.append((nominal, lower, upper))
    nominal, lower, upper = (np.array(c) for c in zip(*rows))
    return units, ParameterBox(nominal, lower, upper, names=tuple(units), positive=False)


def _time(value: Any, key: str = "time") -> np.ndarray:
    if not isinstance(value, (tuple, list)) or len(value) != 3:
        raise ModelError(f"{key}: expected (t0, tf, dt), got {value!r}")
    t0, tf, dt = (_number(v, f"{key}.{k}") for v, k in zip(value, ("t0", "tf", "dt")))
    if tf <= t0:
        raise ModelError(f"{key}: tf = {tf:g} must be greater than t0 = {t0:g}")
    if dt <= 0 or dt > tf - t0:
        raise ModelError(f"{key}.dt: the output step must be in (0, tf - t0 = {tf - t0:g}], got {dt:g}")
    steps = (tf - t0) / dt
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ModelError(f"{key}.dt: tf - t0 = {tf - t0:g} must be a whole number of steps of {dt:g}")
    return np.linspace(t0, tf, int(round(steps)) + 1)


def _signals(value: Any, t_eval: np.ndarray) -> tuple[Signal, ...]:
    if value is None:
        return ()
    if not isinstance(value, Mapping):
        raise ModelError(f"signals: expected a dict name -> (t, values), got {value!r}")
    out = []
    for name, spec in value.items():
        _identifier(name, "signals")
        key = f"signals.{name}"
        if isinstance(spec, Mapping):
            spec = (spec.get("t"), spec.get("values"))
        if not isinstance(spec, (tuple, list)) or len(spec) != 2:
            raise ModelError(f"{key}: expected (t, values), the grid and the values on it, got {spec!r}")
        try:
            t = np.asarray(spec[0], dtype=float)
            values = np.asarray(spec[1], dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"{key}: t and values must be numbers") from None
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ModelError(f"{key}.t: need a strictly increasing grid of at least 2 finite times")
        if values.ndim < 1 or values.shape[0] != t.size or not np.all(np.isfinite(values)):
            raise ModelError(f"{key}.values: need finite values with a first axis of len(t) = {t.size}, got shape "
                             f"{values.shape}")
        if t[0] > t_eval[0] + 1e-12 or t[-1] < t_eval[-1] - 1e-12:
            raise ModelError(f"{key}.t: the grid [{t[0]:g}, {t[-1]:g}] must cover the model's time "
                             f"[{t_eval[0]:g}, {t_eval[-1]:g}]")
        out.append(Signal(name, t, values))
    return tuple(out)


def declarations(namespace: Mapping[str, Any], name: str = "model", overrides: Mapping | None = None) -> Declarations:
    """The model's declarations from a module's namespace (``overrides``: a configuration's ``time`` (t0, tf,
    dt) and ``parameters`` name → (nominal, lower, upper)), each mistake a ModelError naming the key."""
    overrides = dict(overrides or {})
    missing = [k for k in REQUIRED if k not in namespace]
    if missing:
        raise ModelError(f"{missing[0]}: missing (a model file defines {', '.join(REQUIRED)}; optionally "
                         f"{', '.join(OPTIONAL)})")
    for fn in ("control", "dynamics", "output"):
        if not callable(namespace[fn]):
            raise ModelError(f"{fn}: must be a function, got {namespace[fn]!r}")
    states, inputs, outputs = (_names(namespace[k], k) for k in ("states", "inputs", "outputs"))
    units, box = _parameters(namespace["parameters"], overrides.get("parameters", {}))
    long_names, display = namespace.get("long_names", {}) or {}, namespace.get("display", {}) or {}
    for key, value in (("long_names", long_names), ("display", display)):
        if not isinstance(value, Mapping):
            raise ModelError(f"{key}: expected a dict, got {value!r}")
    known = {*states, *units, *inputs, *outputs}
    for key, value in (("long_names", long_names), ("display", display)):
        for n in value:
            if n not in known:
                raise ModelError(f"{key}.{n}: not a state, parameter, input or output of the model")
    for n, spec in display.items():
        if not isinstance(spec, (tuple, list)) or len(spec) != 2 or not isinstance(spec[0], str):
            raise ModelError(f"display.{n}: expected (unit, scale), e.g. ('deg', 57.29578), got {spec!r}")
        _number(spec[1], f"display.{n}.scale")
    x0 = namespace["x0"]
    if not isinstance(x0, Mapping):
        raise ModelError(f"x0: expected a dict state -> initial value, got {x0!r}")
    for key in states:
        if key not in x0:
            raise ModelError(f"x0: no initial value for state {key!r} (states: {', '.join(states)})")
    for key in x0:
        if key not in states:
            raise ModelError(f"x0.{key}: not a state (states: {', '.join(states)})")
    x0_values = np.array([_number(x0[s], f"x0.{s}") for s in states])
    t_eval = _time(overrides["time"], "model.time") if "time" in overrides else _time(namespace["time"])
    if "claims" in namespace:
        raise ModelError("claims: not a declaration of a model file; its requirements are `requirements = [{\"name\": "
                         "..., \"signal\": ..., \"upper\": ...}, ...]`")
    requirements = namespace.get("requirements", ())
    if not isinstance(requirements, (list, tuple)) or not all(isinstance(r, Mapping) for r in requirements):
        raise ModelError(f"requirements: expected a list of dicts (name, signal, lower and/or upper, always, at or "
                         f"eventually, relative, unit), got {requirements!r}")
    title = namespace.get("title", name)
    if not isinstance(title, str):
        raise ModelError(f"title: expected a string, got {title!r}")
    return Declarations(
        name=name, title=title,
        states=_components(states, long_names, display, "state"),
        parameters=_components(units, long_names, display, "parameter"),
        inputs=_components(inputs, long_names, display, "input"),
        outputs=_components(outputs, long_names, display, "output"),
        box=box, x0=x0_values, t_eval=t_eval, signals=_signals(namespace.get("signals"), t_eval),
        control=namespace["control"], dynamics=namespace["dynamics"], output=namespace["output"],
        requirements=tuple(dict(r) for r in requirements))
