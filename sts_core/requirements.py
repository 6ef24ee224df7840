"""Requirements on the reachable set, answered: each one holds, is violated, or is undecided.

A requirement bounds one signal s(t), a state, an output or an input of the system, or its deviation
from the reference (s = v − v̂), by a lower and/or an upper limit, with a temporal operator over the
output times T_s: **always** within a window [t1, t2], **at** one time, or **eventually** within a
window (the fragment of Signal Temporal Logic that Breach and S-TaLiRo falsify). Its robustness on one
trajectory is the signed margin of STL's quantitative semantics (Donzé & Maler 2010):

    m(t) = min(upper − s(t), s(t) − lower),   ρ = min_t m(t) (always, at),  ρ = max_t m(t) (eventually),

positive when the trajectory satisfies it, in the requirement's unit. Three verdicts (:func:`verdict`):

- **holds**: the final over-approximation [r̲(t), r̄(t)] satisfies it at every time it asks about: the
  guaranteed margin ρ̲ = min_t min(upper − r̄_s(t), r̲_s(t) − lower) (max_t for eventually: some time at which
  every trajectory of the bounds satisfies it) is ≥ 0 (:func:`bounds_margin`); as strong as the bounds;
- **violated**: a simulated trajectory has ρ < −tol (beyond its integration error): the counterexample,
  found among the known trajectories or by :func:`search_counterexample`, a projected gradient descent
  of ρ over the box with the exact sensitivities ∂s/∂p;
- **undecided**: the bounds cross the limit and no trajectory found does.

The margin interval [ρ̲, ρ̄] brackets the worst robustness over the box where the bounds hold: ρ̲ from the
bounds, ρ̄ the least robustness among the trajectories simulated. Pure numerics: specifications are
checked against a :class:`~sts_core.description.ProblemDescription`'s names and units, values come in as
arrays [x, y, u] (k, T, n_x + n_y + n_u) as the rest of the engine stacks them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .description import SYMBOLS, ProblemDescription

KEYS = ("name", "signal", "lower", "upper", "always", "at", "eventually", "relative", "unit", "note", "budget")
BUDGET = 50  # simulations of a counterexample search, by default
OPERATORS = ("always", "at", "eventually")
VERDICTS = ("holds", "violated", "undecided")
KIND_PREFIX = {"state": "x", "output": "y", "input": "u"}  # "state.theta2": a name that two kinds share
TIME_RTOL = 1e-9  # a time within this fraction of the horizon of a grid time is that grid time


class RequirementError(ValueError):
    """Mistakes in requirements, one line each: "requirement 'name': key: why"."""


@dataclass(frozen=True)
class Requirement:
    """One requirement, checked against a description. Limits in the signal's stored unit; ``scale``
    turns a stored value into the requirement's ``unit`` (its numbers as the user wrote them); ``index``
    the signal's column in the stacked values [x, y, u]; ``window`` (t1, t2) in s (t1 = t2 for ``at``);
    ``spec`` the specification as given, ``source`` where it came from (the system, the configuration)."""

    name: str
    signal: str
    symbol: str
    index: int
    operator: str
    window: tuple[float, float]
    lower: float | None
    upper: float | None
    relative: bool
    unit: str
    scale: float
    budget: int = BUDGET
    spec: Mapping[str, Any] = field(default_factory=dict, compare=False)
    source: str = "configuration"

    def times(self, t_eval: np.ndarray) -> np.ndarray:
        """Indices of the output times the requirement asks about."""
        tol = TIME_RTOL * max(1.0, abs(float(t_eval[-1] - t_eval[0])))
        return np.flatnonzero((t_eval >= self.window[0] - tol) & (t_eval <= self.window[1] + tol))

    @property
    def text(self) -> str:
        """The requirement in one line, in its own unit: "theta1(t) - ref ∈ [-0.5, 0.5] deg at t = 3.5 s"."""
        s = f"{self.signal} − reference" if self.relative else self.signal
        lo, up = (None if v is None else v * self.scale for v in (self.lower, self.upper))
        bound = (f"{_g(lo)} ≤ {s} ≤ {_g(up)}" if lo is not None and up is not None else
                 f"{s} ≤ {_g(up)}" if up is not None else f"{s} ≥ {_g(lo)}")
        when = (f"at t = {_g(self.window[0])} s" if self.operator == "at" else
                f"{self.operator} in [{_g(self.window[0])}, {_g(self.window[1])}] s")
        return f"{bound}{'' if self.unit == '1' else ' ' + self.unit}, {when}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the specification as given, and what it was resolved to."""
        return {"name": self.name, "signal": self.signal, "symbol": self.symbol, "operator": self.operator,
                "window": list(self.window), "lower": self.lower, "upper": self.upper, "relative": self.relative,
                "unit": self.unit, "scale": self.scale, "budget": self.budget, "text": self.text, "source": self.source,
                "spec": dict(self.spec)}


def _g(v: float) -> str:
    return f"{v:.6g}"


# ----------------------------------------------------------------------------------------------
# Specifications


def merge_specs(shipped: Sequence[Mapping], configured: Sequence[Mapping]) -> list[tuple[Mapping, str]]:
    """The system's requirements (its model file's or plug-in's) with the configuration's added; one of the
    configuration's with the name of a system's replaces it. Returns (spec, source) in that order."""
    out: list[tuple[Mapping, str]] = [(s, "system") for s in shipped]
    position = {s.get("name"): k for k, s in enumerate(shipped) if isinstance(s, Mapping)}
    for spec in configured:
        k = position.pop(spec.get("name"), None) if isinstance(spec, Mapping) else None
        if k is None:
            out.append((spec, "configuration"))
        else:
            out[k] = (spec, "configuration")
    return out


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _time(value: Any, t_eval: np.ndarray) -> float | None:
    if value == "t0":
        return float(t_eval[0])
    if value == "tf":
        return float(t_eval[-1])
    return _number(value)


def _signal(name: str, description: ProblemDescription) -> tuple[str, int, str, str, str, float] | str:
    """(symbol, stacked index, stored unit, display unit, long kind, display scale) of a signal, or why not."""
    kinds = {"x": ("state", description.states), "y": ("output", description.outputs),
             "u": ("input", description.inputs)}
    prefix, _, rest = name.partition(".")
    if rest and prefix in KIND_PREFIX:
        wanted, name = [KIND_PREFIX[prefix]], rest
    else:
        wanted = [sym for sym, _ in SYMBOLS]
    found = [sym for sym in wanted if name in kinds[sym][1].names]
    if not found:
        listing = "; ".join(f"{kind}s: {', '.join(c.names)}" for kind, c in kinds.values())
        return f"{name!r} is not a state, output or input of the system ({listing})"
    if len(found) > 1:
        return (f"{name!r} names a {' and an '.join(kinds[s][0] for s in found)}; write "
                + " or ".join(f"'{kinds[s][0]}.{name}'" for s in found))
    sym = found[0]
    comps = kinds[sym][1]
    k = comps.names.index(name)
    scale, display = comps.display(k)
    return sym, description.slices[sym].start + k, comps.units[k], display, kinds[sym][0], scale


def parse_requirement(spec: Any, description: ProblemDescription, source: str = "configuration",
                      label: str = "requirement") -> Requirement:
    """One specification (a TOML table or a model file's dict) checked against ``description``; every mistake
    of it in one :class:`RequirementError`, a line each naming the requirement and the key."""
    if not isinstance(spec, Mapping):
        raise RequirementError(f"{label}: expected a table (name, signal, lower and/or upper, ...), got {spec!r}")
    name = spec.get("name")
    at = f"{label} {name!r}" if isinstance(name, str) and name.strip() else label
    errors: list[str] = []

    def bad(key: str, why: str) -> None:
        errors.append(f"{at}: {key}: {why}")

    for key in sorted(set(spec) - set(KEYS)):
        bad(key, f"unknown key (known: {', '.join(KEYS)})")
    if not isinstance(name, str) or not name.strip():
        bad("name", f"expected a non-empty string, got {name!r}")
    if "note" in spec and not isinstance(spec["note"], str):
        bad("note", f"expected a string, got {spec['note']!r}")
    signal = spec.get("signal")
    found = None
    if not isinstance(signal, str) or not signal:
        bad("signal", f"expected the name of a state, output or input, got {signal!r}")
    else:
        found = _signal(signal, description)
        if isinstance(found, str):
            bad("signal", found)
            found = None
    scale, unit = 1.0, None
    if found is not None:
        sym, index, own, display, kind, display_scale = found
        unit = spec.get("unit", own)
        if not isinstance(unit, str):
            bad("unit", f"expected a string, got {unit!r}")
        elif unit == own:
            scale = 1.0
        elif unit == display and display_scale > 0:
            scale = display_scale
        else:
            units = own if display == own else f"{own}, or {display} as it is drawn"
            bad("unit", f"{unit!r} does not fit {kind} {signal!r} (its unit: {units})")
    limits = {}
    for key in ("lower", "upper"):
        if key in spec:
            v = _number(spec[key])
            if v is None:
                bad(key, f"expected a finite number, got {spec[key]!r}")
            limits[key] = v
    if not any(k in spec for k in ("lower", "upper")):
        bad("upper", "give a limit: lower, upper, or both")
    elif limits.get("lower") is not None and limits.get("upper") is not None and limits["lower"] > limits["upper"]:
        bad("lower", f"{limits['lower']:g} is greater than upper {limits['upper']:g}: nothing satisfies it")
    budget = spec.get("budget", BUDGET)
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        bad("budget", f"expected a whole number of simulations >= 0, got {budget!r}")
    relative = spec.get("relative", False)
    if relative not in (False, "reference"):
        bad("relative", f"expected \"reference\" (the signal's deviation from the reference), got {relative!r}")
    given = [k for k in OPERATORS if k in spec]
    t = np.asarray(description.t_eval, dtype=float)
    t0, tf = float(t[0]), float(t[-1])
    tol = TIME_RTOL * max(1.0, tf - t0)
    operator, window = "always", (t0, tf)
    if len(given) > 1:
        bad(given[1], f"give one of always, at, eventually (got {', '.join(given)})")
    elif given:
        operator = given[0]
        raw = spec[operator]
        if operator == "at":
            v = _time(raw, t)
            if v is None:
                bad("at", f"expected a time in s (or \"t0\", \"tf\"), got {raw!r}")
            elif not t0 - tol <= v <= tf + tol:
                bad("at", f"{v:g} s lies outside the horizon [{t0:g}, {tf:g}] s")
            elif np.min(np.abs(t - v)) > tol:
                bad("at", f"{v:g} s is not an output time (the bounds exist on the grid {t0:g}:{t[1] - t[0]:g}:{tf:g} s "
                          "only)")
            else:
                v = float(t[np.argmin(np.abs(t - v))])
                window = (v, v)
        else:
            pair = [_time(x, t) for x in raw] if isinstance(raw, (list, tuple)) and len(raw) == 2 else None
            if pair is None or None in pair:
                bad(operator, f"expected a window [t1, t2] in s, got {raw!r}")
            elif pair[0] > pair[1]:
                bad(operator, f"the window [{pair[0]:g}, {pair[1]:g}] ends before it starts")
            elif pair[0] < t0 - tol or pair[1] > tf + tol:
                bad(operator, f"the window [{pair[0]:g}, {pair[1]:g}] s is not within the horizon [{t0:g}, {tf:g}] s")
            elif not np.any((t >= pair[0] - tol) & (t <= pair[1] + tol)):
                bad(operator, f"the window [{pair[0]:g}, {pair[1]:g}] s holds no output time")
            else:
                window = (max(pair[0], t0), min(pair[1], tf))
    if errors:
        raise RequirementError("\n".join(errors))
    sym, index = found[0], found[1]
    lower = None if limits.get("lower") is None else limits["lower"] / scale
    upper = None if limits.get("upper") is None else limits["upper"] / scale
    return Requirement(name.strip(), signal, sym, index, operator, window, lower, upper, relative == "reference",
                       unit, scale, budget, dict(spec), source)


def parse_requirements(specs: Sequence[tuple[Any, str]], description: ProblemDescription,
                       where: str = "requirement") -> tuple[Requirement, ...]:
    """Every (spec, source) of :func:`merge_specs` checked, every mistake of every one at once (one
    :class:`RequirementError`, a line each); names must be distinct."""
    out, errors, seen, count = [], [], {}, {}
    for spec, source in specs:
        k = count[source] = count.get(source, 0) + 1
        label = f"{where} {k}" if source == "configuration" else f"the system's {where} {k}"
        try:
            req = parse_requirement(spec, description, source, label)
        except RequirementError as exc:
            errors += str(exc).splitlines()
            continue
        if req.name in seen:
            errors.append(f"{label} {req.name!r}: name: already used by {seen[req.name]}")
            continue
        seen[req.name] = label
        out.append(req)
    if errors:
        raise RequirementError("\n".join(errors))
    return tuple(out)


# ----------------------------------------------------------------------------------------------
# Robustness


def _signal_values(req: Requirement, V: np.ndarray, reference: np.ndarray, times: np.ndarray) -> np.ndarray:
    """s at the requirement's times, (..., len(times)), in the stored unit."""
    s = V[..., times, req.index]
    return s - reference[times, req.index] if req.relative else s


def _pointwise(req: Requirement, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min(upper − high, low − lower) and which limit binds (+1 the upper, −1 the lower), stored unit; for a
    trajectory low = high = s, for bounds the interval of s."""
    up = np.full(np.shape(high), np.inf) if req.upper is None else req.upper - high
    lo = np.full(np.shape(low), np.inf) if req.lower is None else low - req.lower
    return np.minimum(up, lo), np.where(up <= lo, 1, -1).astype(np.int8)


def _temporal(req: Requirement, m: np.ndarray) -> np.ndarray:
    """The position along the last axis where ρ is decided: argmin (always, at), argmax (eventually); NaN
    rows give 0."""
    filled = np.where(np.isnan(m), np.inf if req.operator != "eventually" else -np.inf, m)
    return np.argmax(filled, axis=-1) if req.operator == "eventually" else np.argmin(filled, axis=-1)


@dataclass(frozen=True)
class Robustness:
    """ρ of trajectories (k,), in the requirement's unit (NaN for a failed one), with where each is decided:
    the output-time index ``t``, the binding limit ``side`` (+1 upper, −1 lower) and the value of the
    signal's component there ``v`` (stored unit, never relative: what the integration error is relative to)."""

    rho: np.ndarray
    t: np.ndarray
    side: np.ndarray
    v: np.ndarray


def robustness(req: Requirement, V: np.ndarray, reference: np.ndarray, t_eval: np.ndarray) -> Robustness:
    """ρ of each trajectory of V (k, T, n_v) (the module docstring; NaN for one with a non-finite value, a
    failed integration); ``reference`` (T, n_v) [x̂, ŷ, û]."""
    V = np.asarray(V, dtype=float)
    times = req.times(t_eval)
    s = _signal_values(req, V, reference, times)
    m, side = _pointwise(req, s, s)
    j = _temporal(req, m)
    rows = np.arange(len(V))
    rho = m[rows, j] * req.scale
    rho[~np.all(np.isfinite(V.reshape(len(V), -1)), axis=1)] = np.nan  # a failed trajectory: no robustness
    return Robustness(rho, times[j], side[rows, j], V[rows, times[j], req.index])


def bounds_margin(req: Requirement, lower: np.ndarray, upper: np.ndarray, reference: np.ndarray,
                  t_eval: np.ndarray) -> tuple[float, int, int]:
    """(ρ̲, the output-time index where it is decided, the binding limit: +1 upper, −1 lower) of the bounds
    (T, n_v): the least robustness any trajectory inside them can have (always, at), or for eventually the
    best time at which every trajectory inside them satisfies the requirement; the requirement's unit."""
    times = req.times(t_eval)
    lo = _signal_values(req, np.asarray(lower, dtype=float), reference, times)
    hi = _signal_values(req, np.asarray(upper, dtype=float), reference, times)
    m, side = _pointwise(req, lo, hi)
    j = int(_temporal(req, m))
    return float(m[j] * req.scale), int(times[j]), int(side[j])


def tolerance(req: Requirement, v: float, rtol: float, atol: float) -> float:
    """The trajectories' integration error at a value v of the signal's component (stored unit), in the
    requirement's unit: atol + rtol·|v| (the containment tolerance of :func:`sts_core.validation.tolerance`)."""
    return (atol + rtol * abs(v)) * abs(req.scale)


def gradient(req: Requirement, S: np.ndarray, t: int, side: int) -> np.ndarray:
    """∂ρ/∂p (n_p,) where ρ is decided at output time ``t`` on limit ``side``: −∂s/∂p below an upper limit,
    +∂s/∂p above a lower one (S (T, n_v, n_p) the stacked sensitivities [S^x; S^y; S^u] of one trajectory)."""
    return -side * S[t, req.index] * req.scale


BOUNDS = ("confirmed", "unchecked", "contradicted")  # no known trajectory outside; not checked; some outside


def verdict(margin_lower: float, margin_upper: float, tol: float, bounds: str = "confirmed") -> tuple[str, str]:
    """(verdict, why) from the bounds' margin ρ̲, the least margin of a simulated trajectory ρ̄ (NaN: none), its
    tolerance, and the state of the final bounds: ``"confirmed"`` (no known trajectory outside them),
    ``"unchecked"`` (the refinement did not run: holds then says so) or ``"contradicted"`` (known trajectories
    leave them: a margin of theirs proves nothing, so nothing holds)."""
    if bounds not in BOUNDS:
        raise ValueError(f"bounds: expected one of {', '.join(BOUNDS)}, got {bounds!r}")
    if np.isfinite(margin_upper) and margin_upper < -tol:
        return "violated", f"a simulated trajectory violates it by {-margin_upper:.4g}"
    if margin_lower >= 0 and bounds == "confirmed":
        return "holds", f"the final bounds satisfy it with margin {margin_lower:.4g}"
    if margin_lower >= 0 and bounds == "unchecked":
        return "holds", (f"the final bounds satisfy it with margin {margin_lower:.4g} (bounds not checked against "
                         "the known trajectories: the refinement did not run)")
    if margin_lower >= 0:
        return "undecided", (f"the final bounds satisfy it (margin {margin_lower:.4g}), but known trajectories leave "
                             "the bounds elsewhere: they are not confirmed")
    return "undecided", (f"the final bounds cross the limit by {-margin_lower:.4g} and no simulated trajectory "
                         "violates it" + (f" (the nearest comes within {margin_upper:.4g})"
                                          if np.isfinite(margin_upper) else ""))


# ----------------------------------------------------------------------------------------------
# The counterexample search

Evaluate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, eq=False)
class Search:
    """What :func:`search_counterexample` found: the least robust point ``p`` (n_p,) with ρ ``rho``, its values
    ``V`` (T, n_v) and where it is decided (``t``, ``side``); every point simulated (``P``, ``V_all``, ``rho_all``)
    and their number ``n_simulations``; ``found``: ρ < −tol."""

    p: np.ndarray | None
    rho: float
    V: np.ndarray | None
    t: int
    side: int
    P: np.ndarray
    V_all: np.ndarray
    rho_all: np.ndarray
    n_simulations: int
    found: bool


def search_counterexample(req: Requirement, evaluate: Evaluate, starts: np.ndarray, box_lower: np.ndarray,
                          box_upper: np.ndarray, reference: np.ndarray, t_eval: np.ndarray, *, budget: int = 50,
                          rtol: float = 0.0, atol: float = 0.0, trials: Sequence[float] = (0.3, 1.0, 3.0)) -> Search:
    """Projected gradient descent of ρ over the box from each start in turn, until a violation beyond the
    integration tolerance is found or ``budget`` simulations are spent. ``evaluate(P)`` → ([x, y, u]
    (k, T, n_v), [S^x; S^y; S^u] (k, T, n_v, n_p)) with NaN rows for failures.

    In box coordinates z = (p − p̲)/(p̄ − p̲) ∈ [0, 1]ⁿ the step is d = −∂ρ/∂z with the components that would
    leave the box dropped; the linear model ρ(z + αd) ≈ ρ − α‖d‖² gives the step α that reaches
    ρ = −max(ρ/4, tol); ``trials`` of it (clipped to the box) are simulated as one batch and the best kept; a batch
    that improves nothing shrinks α tenfold, and two in a row end the start."""
    lo, hi = np.asarray(box_lower, dtype=float), np.asarray(box_upper, dtype=float)
    w = hi - lo
    free = w > 0
    P_all, V_all, rho_all = [], [], []
    best = {"rho": np.inf, "p": None, "V": None, "t": 0, "side": 1}
    spent = 0

    def run(P: np.ndarray):
        nonlocal spent
        V, S = evaluate(P)
        spent += len(P)
        r = robustness(req, V, reference, t_eval)
        P_all.append(P)
        V_all.append(V)
        rho_all.append(r.rho)
        for k in range(len(P)):
            if np.isfinite(r.rho[k]) and r.rho[k] < best["rho"]:
                best.update(rho=float(r.rho[k]), p=P[k].copy(), V=V[k], t=int(r.t[k]), side=int(r.side[k]))
        return r, S

    def violated() -> bool:
        return best["p"] is not None and best["rho"] < -tolerance(req, float(best["V"][best["t"], req.index]), rtol,
                                                                     atol)

    for start in np.atleast_2d(np.asarray(starts, dtype=float)):
        if spent >= budget or violated():
            break
        r, S = run(np.clip(start, lo, hi)[None, :])
        if not np.isfinite(r.rho[0]):
            continue
        p, rho, g = start.copy(), float(r.rho[0]), gradient(req, S[0], int(r.t[0]), int(r.side[0]))
        shrink, failures = 1.0, 0
        while spent + len(trials) <= budget and not violated() and failures < 2:
            z = np.where(free, (p - lo) / np.where(free, w, 1.0), 0.0)
            d = np.where(free, -g * w, 0.0)
            d[((z <= 0) & (d < 0)) | ((z >= 1) & (d > 0))] = 0.0
            norm2 = float(d @ d)
            if not np.isfinite(norm2) or norm2 == 0.0:
                break  # a stationary point of the box: no descent direction
            target = -max(abs(rho) / 4, tolerance(req, float(r.v[0]), rtol, atol))
            alpha = shrink * (rho - target) / norm2
            Z = np.clip(z[None, :] + np.asarray(trials)[:, None] * alpha * d[None, :], 0.0, 1.0)
            P = np.where(free, lo + Z * w, lo)
            rt, St = run(P)
            k = int(np.nanargmin(np.where(np.isfinite(rt.rho), rt.rho, np.inf)))
            if np.isfinite(rt.rho[k]) and rt.rho[k] < rho:
                p, rho = P[k], float(rt.rho[k])
                g = gradient(req, St[k], int(rt.t[k]), int(rt.side[k]))
                r = Robustness(rt.rho[k:k + 1], rt.t[k:k + 1], rt.side[k:k + 1], rt.v[k:k + 1])
                shrink, failures = 1.0, 0
            else:
                shrink, failures = shrink / 10, failures + 1
    n_v = len(reference[0])
    return Search(best["p"], best["rho"], best["V"], best["t"], best["side"],
                  np.concatenate(P_all) if P_all else np.empty((0, len(lo))),
                  np.concatenate(V_all) if V_all else np.empty((0, len(t_eval), n_v)),
                  np.concatenate(rho_all) if rho_all else np.empty(0), spent, violated())
