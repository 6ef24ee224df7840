"""A pool of controller designs for ``sts-reach compare``: a TOML file (the default pool is
``workflow/data/pool.toml``) read and validated whole before any work.

Each ``[[design]]`` names a design and overrides what defines its controller (for the STS system: Q,
R, S or their scalings, W_u, the final pose, or a tabulated gain); ``[generate]`` adds a Latin
hypercube of diagonal scalings; ``[run]`` holds the run configuration every design shares (sampling,
trust, horizon); ``[[metric]]`` and ``[compare]`` say how designs are ranked. A structural mistake
(unknown key, wrong shape, an R that is not positive definite, a repeated name) is a :class:`PoolError`
naming the entry and the key. A design whose problem cannot be built (a Riccati solve or a motion plan
that fails) is not an input mistake: it is kept as a failed design with its reason.
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

from ..config import ConfigError, RunConfig, plugin_for, read_toml_file

POOL_FILE = "data/pool.toml"
TOP_KEYS = ("compare", "run", "design", "generate", "metric")
COMPARE_KEYS = {"baseline": str, "combine": str, "normalise": str, "parallel_designs": int}
METRIC_KEYS = ("name", "variable", "components", "at", "reduce", "weight", "group", "requirement")
VARIABLES = {"x": "states", "y": "outputs", "u": "inputs"}


class PoolError(ConfigError):
    """A pool file is not valid: the message names the entry and the key."""


@dataclass(frozen=True)
class Metric:
    """A worst-case deviation from the reference (:func:`sts_core.ranking.worst_case_deviation`), or, with
    ``requirement``, how far the bounds fall short of that requirement: −ρ̲, the negated margin of the bounds
    (:func:`sts_core.requirements.bounds_margin`; negative where it holds with room), normalised by the
    magnitude of the normaliser's."""

    name: str
    variable: str  # x, y or u ("" for a requirement's margin)
    components: tuple[str, ...]
    at: str = "horizon"  # "tf" or "horizon"
    reduce: str = "max"  # over the components: "max" or "norm"
    weight: float = 1.0
    group: str = ""  # the trade-off plot's axes are the first two groups
    requirement: str = ""  # the name of one of the run's requirements

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "variable": self.variable, "components": list(self.components), "at": self.at,
                "reduce": self.reduce, "weight": self.weight, "group": self.group, "requirement": self.requirement}


@dataclass(frozen=True, eq=False)
class Design:
    """One design: its entry as given, the run configuration it makes, or why it could not be built."""

    name: str
    entry: dict
    config: RunConfig | None
    error: str | None = None

    @property
    def key(self) -> str:
        """Where its results live in the comparison store: a function of its configuration alone
        (renaming a design recomputes nothing; changing it recomputes it only)."""
        if self.config is not None:
            return self.config.hash
        return "failed-" + hashlib.sha256(json.dumps(self.entry, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class Pool:
    designs: tuple[Design, ...]
    metrics: tuple[Metric, ...]
    baseline: str
    combine: str = "sum"
    normalise: str = "baseline"
    parallel_designs: int = 4
    source: str = ""
    run: dict = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.designs)

    @cached_property
    def shared(self) -> RunConfig:
        """The run configuration every design shares (its problem built once: the metrics' components, the
        schema)."""
        return RunConfig.from_dict(self.run)

    def design(self, name: str) -> Design:
        return next(d for d in self.designs if d.name == name)

    def describe(self) -> dict[str, Any]:
        """The pool as JSON-ready data (kept in the comparison store's attributes)."""
        return {"source": self.source, "baseline": self.baseline, "combine": self.combine, "normalise": self.normalise,
                "metrics": [m.to_dict() for m in self.metrics],
                "designs": [{"name": d.name, "entry": d.entry, "key": d.key, "error": d.error} for d in self.designs]}


def _read_toml(path: str | Path | None) -> tuple[dict, str, Path | None]:
    if path is None:
        with resources.files("workflow").joinpath(POOL_FILE).open("rb") as fh:
            return tomllib.load(fh), "the default pool", None
    path = Path(path)
    return read_toml_file(path, "pool", PoolError), str(path), path.parent


def _metrics(where: str, raw: Any, description, requirements: tuple = ()) -> tuple[Metric, ...]:
    if not isinstance(raw, list) or not raw:
        raise PoolError(f"{where}: metric: expected at least one [[metric]] table")
    out, seen, errors = [], set(), []
    for k, m in enumerate(raw, start=1):
        at = f"{where}: metric {k}"
        if not isinstance(m, dict):
            errors.append(f"{at}: expected a table, got {m!r}")
            continue
        name = m.get("name")
        if isinstance(name, str) and name:
            at = f"{at} ({name!r})"
        bad = []
        for key in sorted(set(m) - set(METRIC_KEYS)):
            bad.append(f"{at}: key {key!r}: unknown (known: {', '.join(METRIC_KEYS)})")
        if not isinstance(name, str) or not name or name in seen:
            bad.append(f"{at}: key 'name': expected a distinct non-empty string, got {name!r}")
        seen.add(name)
        requirement = m.get("requirement", "")
        names = [r.name for r in requirements]
        if requirement:
            if not isinstance(requirement, str) or requirement not in names:
                bad.append(f"{at}: key 'requirement': expected the name of one of the run's requirements "
                           f"({', '.join(map(repr, names)) or 'it has none'}), got {requirement!r}")
            for key in ("variable", "components", "at", "reduce"):
                if key in m:
                    bad.append(f"{at}: key {key!r}: a requirement's margin is read as the requirement says; give "
                               "variable and components, or requirement")
        else:
            for key in ("variable", "components"):
                if key not in m:
                    bad.append(f"{at}: key {key!r}: missing (or give requirement, the name of one of the run's "
                               "requirements)")
            if "variable" in m and (not isinstance(m["variable"], str) or m["variable"] not in VARIABLES):
                bad.append(f"{at}: key 'variable': expected one of x, y, u, got {m['variable']!r}")
            elif "variable" in m and "components" in m:
                known = getattr(description, VARIABLES[m["variable"]]).names
                comps = m["components"]
                if not isinstance(comps, list) or not comps or any(c not in known for c in comps):
                    bad.append(f"{at}: key 'components': expected names among {', '.join(known)}, got {comps!r}")
            if m.get("at", "horizon") not in ("tf", "horizon"):
                bad.append(f"{at}: key 'at': expected \"tf\" or \"horizon\", got {m['at']!r}")
            if m.get("reduce", "max") not in ("max", "norm"):
                bad.append(f"{at}: key 'reduce': expected \"max\" or \"norm\", got {m['reduce']!r}")
        w = m.get("weight", 1.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w >= 0:
            bad.append(f"{at}: key 'weight': expected a non-negative number, got {w!r}")
        if not isinstance(m.get("group", ""), str):
            bad.append(f"{at}: key 'group': expected a string, got {m['group']!r}")
        if bad:
            errors += bad
            continue
        out.append(Metric(name, m.get("variable", ""), tuple(m.get("components", ())), m.get("at", "horizon"),
                          m.get("reduce", "max"), float(w), m.get("group", ""), requirement))
    if errors:
        raise PoolError("\n".join(errors))
    if sum(m.weight for m in out) <= 0:
        raise PoolError(f"{where}: metric: the weights sum to 0; give at least one positive weight")
    return tuple(out)


def default_metrics(config: RunConfig) -> tuple[Metric, ...]:
    """The metrics of a pool that names none, for a system other than the paper's: each requirement's
    shortfall when the run has requirements, else each state's worst-case deviation over the horizon."""
    names = config.requirement_names
    if names:
        return tuple(Metric(f"shortfall of {n}", "", (), requirement=n, group="requirements") for n in names)
    return tuple(Metric(f"{n} over the horizon", "x", (n,), group="states") for n in config.description.states.names)


def _generated(where: str, gen: Any, generate) -> list[dict]:
    if not isinstance(gen, dict):
        raise PoolError(f"{where}: generate: expected a [generate] table")
    if generate is None:
        raise PoolError(f"{where}: generate: this system's plug-in cannot generate designs")
    try:
        return generate(gen)
    except ValueError as exc:
        raise PoolError(f"{where}: generate: {exc}") from None


def _design(where: str, label: str, entry: Any, seen: dict, keys: dict, plugin, shared: RunConfig,
            folder: Path | None, describe: bool) -> Design:
    """One ``[[design]]`` entry checked and built (``seen``: names so far, ``keys``: configurations so far)."""
    at = f"{where}: {label}"
    if not isinstance(entry, dict):
        raise PoolError(f"{at}: expected a table, got {entry!r}")
    name = entry.get("name")
    if not isinstance(name, str) or not name.strip():
        raise PoolError(f"{at}: key 'name': expected a non-empty string, got {name!r}")
    if name in seen:
        raise PoolError(f"{at} ({name!r}): key 'name': the name is already used by {seen[name]}")
    seen[name] = label
    at = f"{at} ({name!r})"
    if not isinstance(entry.get("note", ""), str):
        raise PoolError(f"{at}: key 'note': expected a string, got {entry['note']!r}")
    body = {key: v for key, v in entry.items() if key not in ("name", "note")}
    mistakes = []
    while True:  # a plugin names the first wrong key: set it aside and check the rest, to report every one
        try:
            user = plugin.design(body, shared.data, folder)
            break
        except (ValueError, TypeError) as exc:
            mistakes.append(f"{at}: key {exc}")
            key = str(exc).split(":")[0].strip("'\" ")
            if key not in body:
                break
            body.pop(key)
    if mistakes:
        raise PoolError("\n".join(mistakes))
    merged = copy.deepcopy(shared.data)
    for section, table in user.items():
        for key, value in table.items():  # None: the shared key does not apply to this design
            if value is None:
                merged[section].pop(key, None)
            else:
                merged[section][key] = value
    try:  # its keys only: the problem of each design is built once every design's keys are good
        config, error = RunConfig.from_dict(merged, describe=False), None
    except ConfigError as exc:
        raise PoolError("\n".join(f"{at}: {line}" for line in str(exc).splitlines())) from None
    except Exception as exc:  # the design's problem cannot be built: a failed design, not an input mistake
        config, error = None, f"{type(exc).__name__}: {exc}"
    design = Design(name, dict(entry), config, error)
    if config is not None and design.key in keys:
        raise PoolError(f"{at}: the same controller as {keys[design.key]}: give it once (one name per "
                        "configuration)")
    keys[design.key] = f"{label} ({name!r})"
    return design


def _described(design: Design) -> Design:
    """The design with its problem built (the description, the requirements), or failed with the reason."""
    if design.config is None:
        return design
    try:
        design.config.description
        design.config.requirements
    except Exception as exc:  # a Riccati solve, a motion plan, a model's LQR that fails: data, not a mistake
        return Design(design.name, design.entry, None, f"{type(exc).__name__}: {exc}")
    return design


def load_pool(path: str | Path | None = None, base: RunConfig | dict | None = None,
              overrides: dict[str, Any] | None = None) -> Pool:
    """The pool at ``path`` (default: the shipped one), every design's run configuration built on
    ``base`` (default: the paper's), then the pool's ``[run]``, then ``overrides`` ("section.key" → value)."""
    raw, where, folder = _read_toml(path)
    return pool_from_tables(raw, where, folder, base, overrides)


def pool_from_tables(raw: dict, where: str, folder: Path | None = None, base: RunConfig | dict | None = None,
                     overrides: dict[str, Any] | None = None, describe: bool = True) -> Pool:
    """A pool from its TOML tables (``where`` names it in messages; ``folder``: what its paths are relative to),
    as :func:`load_pool` reads one from a file. ``describe`` False: each design's problem built where it is
    analysed (:func:`workflow.design.compare.analyse_design`), a design it fails for failing there."""
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise PoolError(f"{where}: key {unknown[0]!r}: unknown (known: {', '.join(TOP_KEYS)})")
    for key in ("compare", "run", "generate"):
        if key in raw and not isinstance(raw[key], dict):
            raise PoolError(f"{where}: {key}: expected a [{key}] table, got {raw[key]!r}")
    run = copy.deepcopy(base.data if isinstance(base, RunConfig) else (base or {}))
    RunConfig.from_dict(run, **(overrides or {}))  # the base and the command line's own mistakes: ConfigError
    for section, table in raw.get("run", {}).items():
        if not isinstance(table, dict):
            raise PoolError(f"{where}: run.{section}: expected a table")
        run.setdefault(section, {}).update(table)
    try:  # a model file's path in [run] is relative to the pool's file; its keys only: no design is built yet
        shared = RunConfig.from_dict(run, base=folder, describe=False, **(overrides or {}))
    except ConfigError as exc:
        raise PoolError(f"{where}: run.{exc}") from None
    plugin = plugin_for(shared.system)
    if plugin.design is None:
        raise PoolError(f"{where}: run.problem.system: the system {shared.system!r} has no controller designs to compare")

    errors: list[str] = []  # every mistake below is reported, each on its line, not the first one only
    cmp = raw.get("compare", {})
    for key, value in cmp.items():
        if key not in COMPARE_KEYS:
            errors.append(f"{where}: compare.{key}: unknown key (known: {', '.join(COMPARE_KEYS)})")
        elif not isinstance(value, COMPARE_KEYS[key]) or isinstance(value, bool):
            errors.append(f"{where}: compare.{key}: expected a {COMPARE_KEYS[key].__name__}, got {value!r}")
    known = {k: v for k, v in cmp.items() if k in COMPARE_KEYS and isinstance(v, COMPARE_KEYS[k])
             and not isinstance(v, bool)}
    combine, normalise = known.get("combine", "sum"), known.get("normalise", "baseline")
    if combine not in ("sum", "max"):
        errors.append(f"{where}: compare.combine: expected \"sum\" or \"max\", got {combine!r}")
    if normalise not in ("baseline", "best", "none"):
        errors.append(f"{where}: compare.normalise: expected \"baseline\", \"best\" or \"none\", got {normalise!r}")
    parallel = known.get("parallel_designs", 4)
    if parallel < 1:
        errors.append(f"{where}: compare.parallel_designs: must be at least 1, got {parallel}")
    # no [[metric]]: the shipped pool's for the STS system (tracking and shoulder loads), else the system's own
    try:
        if "metric" in raw:
            metrics = _metrics(where, raw["metric"], shared.description, shared.requirements)
        elif shared.system == "sts":
            metrics = _metrics("the default pool", _read_toml(None)[0]["metric"], shared.description,
                               shared.requirements)
        else:
            metrics = default_metrics(shared)
    except PoolError as exc:
        errors.append(str(exc))

    entries = raw.get("design", [])
    if not isinstance(entries, list):
        raise PoolError("\n".join([*errors, f"{where}: design: expected [[design]] tables"]))
    labels = [f"design {k}" for k in range(1, len(entries) + 1)]
    if "generate" in raw:
        try:
            made = _generated(where, raw["generate"], plugin.generate)
        except PoolError as exc:
            errors.append(str(exc))
            made = []
        entries = [*entries, *made]
        labels += [f"[generate] design {k}" for k in range(1, len(made) + 1)]
    if not entries and not errors:
        raise PoolError(f"{where}: design: the pool has no designs")
    designs, seen, keys = [], {}, {}
    for label, entry in zip(labels, entries):
        try:
            design = _design(where, label, entry, seen, keys, plugin, shared, folder, describe)
        except PoolError as exc:
            errors.append(str(exc))
            continue
        designs.append(design)
    if errors:
        raise PoolError("\n".join(errors))
    if describe:  # each design's problem (for STS its Riccati solve): one that cannot be built is a failed design
        designs = [_described(d) for d in designs]
    baseline = cmp.get("baseline", designs[0].name)
    if baseline not in seen:
        raise PoolError(f"{where}: compare.baseline: no design is named {baseline!r}")
    return Pool(tuple(designs), metrics, baseline, combine, normalise, parallel, where, shared.data)
