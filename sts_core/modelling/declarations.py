"""What a model file declares: its names and units, the parameter box, x0 (numbers, or a function of the
parameters: an uncertain initial state), the time grid, tabulated signals, its design variables (a
controller's constants, ``design``), its requirements, and its functions: ``control`` (or, for the paper's
LQR designed by the tool, ``nominal_input`` and ``lqr``), ``dynamics`` and ``output``, and the motion it tracks
(``reference_motion``, drawn in the report); each mistake a
:class:`ModelError` naming the key."""

from __future__ import annotations

import keyword
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from ..description import Components
from ..parameters import ParameterBox


class ModelError(ValueError):
    """A mistake in a model (a declaration, an equation): "key: why"."""


@dataclass(frozen=True, eq=False)
class Signal:
    """A tabulated signal of t: values (len(t), *shape) on the increasing grid t, linearly interpolated; or,
    given its ``slopes`` (dv/dt at the grid times, the same shape), the cubic Hermite interpolant (continuously
    differentiable: what the LQR the tool designs tabulates, so that its closed loop has no kink at every node)."""

    name: str
    t: np.ndarray
    values: np.ndarray
    slopes: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return self.values.shape[1:]

    @property
    def width(self) -> int:
        return int(np.prod(self.shape, dtype=int))


@dataclass(frozen=True)
class DesignVariable:
    """A design variable: a controller's constant (``design = {"KP": (20.0, 5.0, 80.0)}``), or one factor per
    diagonal entry of an LQR weight (``Q_scale``...); ``nominal``, ``lower``, ``upper`` of its ``size`` entries;
    ``scale`` how a search samples it ("log" or "linear")."""

    name: str
    nominal: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    unit: str = "1"
    scale: str = "linear"
    kind: str = "constant"  # "constant": a symbol of the equations (control's d); "lqr": a factor of a weight

    @property
    def size(self) -> int:
        return len(self.nominal)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "nominal": list(self.nominal), "lower": list(self.lower),
                "upper": list(self.upper), "unit": self.unit, "scale": self.scale, "kind": self.kind}


LQR_WEIGHTS = ("Q", "R", "S")
LQR_SCALE = (0.1, 10.0)  # the range of a factor of an LQR weight's diagonal entry, as the STS search's


@dataclass(frozen=True, eq=False)
class Declarations:
    """A model's declarations, validated (:func:`declarations`). ``x0`` the initial state's numbers (at the
    nominal parameters when ``x0_function`` gives it as a function of them); ``design`` the design variables and
    ``design_values`` the values this run takes (name → tuple); ``lqr`` the LQR's weights (Q, R, S as matrices)
    when the model leaves ``control`` to the tool (``nominal_input`` then gives û(t)); ``computed`` signals
    that the tool derived (the LQR's x̂, û, K), which are not a part of the model's identity."""

    name: str
    title: str
    states: Components
    parameters: Components
    inputs: Components
    outputs: Components
    box: ParameterBox
    x0: np.ndarray | None
    t_eval: np.ndarray
    signals: tuple[Signal, ...]
    control: Callable | None
    dynamics: Callable
    output: Callable
    requirements: tuple[Mapping[str, Any], ...] = ()
    x0_function: Callable | None = None
    design: tuple[DesignVariable, ...] = ()
    design_values: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    nominal_input: Callable | None = None
    lqr: Mapping[str, np.ndarray] | None = None
    computed: tuple[Signal, ...] = ()
    reference: Callable | None = None

    @property
    def all_signals(self) -> tuple[Signal, ...]:
        """The model's tabulated signals, then those the tool computed."""
        return self.signals + self.computed

    def value(self, name: str) -> tuple[float, ...]:
        """The value this run takes of a design variable."""
        return self.design_values[name]

    def describe(self) -> dict[str, Any]:
        """Everything declared but the functions and the requirements, JSON-ready (a part of the model's
        identity: requirements are questions asked of the results, not a part of them)."""
        out = {"name": self.name, "title": self.title,
               **{kind: {"names": list(c.names), "units": list(c.units), "long_names": list(c.long_names)}
                  for kind, c in (("states", self.states), ("parameters", self.parameters),
                                  ("inputs", self.inputs), ("outputs", self.outputs))},
               "box": self.box.to_dict(), "x0": None if self.x0_function else self.x0.tolist(),
               "t_eval": [float(self.t_eval[0]), float(self.t_eval[-1]), len(self.t_eval)],
               "signals": {s.name: {"t": s.t.tolist(), "values": s.values.tolist()} for s in self.signals}}
        if self.design:  # the design space; the values a run takes are its configuration's
            out["design"] = [v.to_dict() for v in self.design]
        if self.lqr is not None:
            out["lqr"] = {k: np.asarray(v).tolist() for k, v in self.lqr.items()}
        return out


REQUIRED = ("states", "parameters", "inputs", "outputs", "x0", "time", "dynamics", "output")
OPTIONAL = ("control", "nominal_input", "lqr", "design", "title", "long_names", "display", "signals", "requirements",
            "reference_motion")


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


def _design(value: Any) -> tuple[DesignVariable, ...]:
    """``design`` name → (nominal, lower, upper[, unit]): a controller's constants, scalars."""
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise ModelError(f"design: expected a dict name -> (nominal, lower, upper), got {value!r}")
    out = []
    for name, spec in value.items():
        _identifier(name, "design")
        key = f"design.{name}"
        if not isinstance(spec, (tuple, list)) or len(spec) not in (3, 4):
            raise ModelError(f"{key}: expected (nominal, lower, upper) or (nominal, lower, upper, unit), got {spec!r}")
        nominal, lower, upper = (_number(v, f"{key}.{part}") for v, part in zip(spec[:3], ("nominal", "lower", "upper")))
        if not lower <= nominal <= upper:
            raise ModelError(f"{key}: nominal {nominal:g} lies outside its range [{lower:g}, {upper:g}]")
        unit = spec[3] if len(spec) == 4 else "1"
        if not isinstance(unit, str):
            raise ModelError(f"{key}: the unit must be a string, got {unit!r}")
        out.append(DesignVariable(name, (nominal,), (lower,), (upper,), unit,
                                  "log" if lower > 0 else "linear"))
    return tuple(out)


def _design_values(variables: list[DesignVariable], overrides: Mapping) -> dict[str, tuple[float, ...]]:
    """Each design variable's value: the configuration's (``model.design``; a number, or one per entry) within its
    range, else its nominal."""
    if not isinstance(overrides, Mapping):
        raise ModelError(f"model.design: expected a table of name = value, got {overrides!r}")
    by_name = {v.name: v for v in variables}
    unknown = sorted(set(overrides) - set(by_name))
    if unknown:
        raise ModelError(f"model.design.{unknown[0]}: not a design variable of the model (its design variables: "
                         f"{', '.join(by_name) or 'none'})")
    values = {}
    for v in variables:
        given = overrides.get(v.name, v.nominal)
        key = f"model.design.{v.name}"
        if isinstance(given, (list, tuple)):
            if len(given) != v.size:
                raise ModelError(f"{key}: expected {v.size} values (one per entry), got {len(given)}")
            vals = tuple(_number(g, key) for g in given)
        else:
            vals = (_number(given, key),) * v.size
        for x, lo, hi in zip(vals, v.lower, v.upper):
            if not lo <= x <= hi:
                raise ModelError(f"{key}: {x:g} lies outside its range [{lo:g}, {hi:g}]")
        values[v.name] = vals
    return values


def _lqr(value: Any, n_x: int, n_u: int) -> dict[str, np.ndarray]:
    """``lqr`` {"Q": ..., "R": ..., "S": ...}: diagonals or matrices, checked (sts_core.lqr.check_weights)."""
    from ..lqr import check_weights

    if not isinstance(value, Mapping) or set(value) != set(LQR_WEIGHTS):
        raise ModelError(f"lqr: expected a dict with exactly Q ({n_x} entries), R ({n_u}) and S ({n_x}), as diagonals "
                         f"or matrices, got {value!r}")
    try:
        Q, R, S = check_weights(value["Q"], value["R"], value["S"], n_x, n_u)
    except ValueError as exc:
        raise ModelError(f"lqr.{exc}") from None
    return {"Q": Q, "R": R, "S": S}


def _lqr_design(weights: Mapping[str, np.ndarray]) -> list[DesignVariable]:
    """Q_scale, R_scale, S_scale: one factor per diagonal entry of each weight (nominal 1), as the STS search's."""
    return [DesignVariable(f"{W}_scale", (1.0,) * len(weights[W]), (LQR_SCALE[0],) * len(weights[W]),
                           (LQR_SCALE[1],) * len(weights[W]), "1", "log", "lqr") for W in LQR_WEIGHTS]


def declarations(namespace: Mapping[str, Any], name: str = "model", overrides: Mapping | None = None) -> Declarations:
    """The model's declarations from a module's namespace (``overrides``: a configuration's ``time`` (t0, tf,
    dt), ``parameters`` name → (nominal, lower, upper) and ``design`` name → value), each mistake a ModelError
    naming the key."""
    overrides = dict(overrides or {})
    missing = [k for k in REQUIRED if k not in namespace]
    if missing:
        raise ModelError(f"{missing[0]}: missing (a model file defines {', '.join(REQUIRED)}, and control or "
                         f"nominal_input and lqr; optionally {', '.join(OPTIONAL[3:])})")
    has_control, has_lqr = "control" in namespace, "nominal_input" in namespace or "lqr" in namespace
    if has_control and has_lqr:
        raise ModelError("control: give control, or nominal_input and lqr (the finite-horizon LQR designed by "
                         "sts-reach along the nominal motion), not both")
    if not has_control and not ("nominal_input" in namespace and "lqr" in namespace):
        missing = "control" if not has_lqr else ("lqr" if "lqr" not in namespace else "nominal_input")
        raise ModelError(f"{missing}: missing (a model file gives control(t, x, p, m), or nominal_input(t, m) and "
                         "lqr = {\"Q\": ..., \"R\": ..., \"S\": ...} for the LQR designed by sts-reach)")
    for fn in ("control", "nominal_input", "dynamics", "output", "reference_motion"):
        if fn in namespace and not callable(namespace[fn]):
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
    x0, x0_values, x0_function = namespace["x0"], None, None
    if callable(x0):
        x0_function = x0
    elif not isinstance(x0, Mapping):
        raise ModelError(f"x0: expected a dict state -> initial value, or a function x0(p, m) returning one, got {x0!r}")
    else:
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
    lqr = _lqr(namespace["lqr"], len(states), len(inputs)) if "lqr" in namespace else None
    design = _design(namespace.get("design"))
    if lqr is not None:
        clash = [v.name for v in design if v.name in {f"{W}_scale" for W in LQR_WEIGHTS}]
        if clash:
            raise ModelError(f"design.{clash[0]}: the LQR's own design variable (one factor per diagonal entry)")
        design = (*design, *_lqr_design(lqr))
    values = _design_values(list(design), overrides.get("design", {}))
    return Declarations(
        name=name, title=title,
        states=_components(states, long_names, display, "state"),
        parameters=_components(units, long_names, display, "parameter"),
        inputs=_components(inputs, long_names, display, "input"),
        outputs=_components(outputs, long_names, display, "output"),
        box=box, x0=x0_values, t_eval=t_eval, signals=_signals(namespace.get("signals"), t_eval),
        control=namespace.get("control"), dynamics=namespace["dynamics"], output=namespace["output"],
        requirements=tuple(dict(r) for r in requirements), x0_function=x0_function, design=design,
        design_values=values, nominal_input=namespace.get("nominal_input"), lqr=lqr,
        reference=namespace.get("reference_motion"))
