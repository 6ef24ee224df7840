"""Run configuration: a TOML file; the defaults of every run are ``workflow/data/defaults.toml``, those
of a system its own (the STS system's: ``sts_core/systems/sts/data/sts.toml``).

Parsed as data (tomllib), validated whole before any work starts: unknown keys and bad values are
errors naming the key. The canonical JSON of the configuration and its hash go into the store.

``[problem] system`` chooses the system: a plug-in (:data:`PLUGINS`, or one of ``sts_core.systems``)
owns its sections and builds the :class:`~sts_core.description.ProblemDescription` from them; or
``[problem] model = "FILE"`` gives a model file (:mod:`workflow.model_file`), with an optional
``[model]`` section (``time``, ``parameters``) over its declarations. The generic sections (problem,
integration, sampling, falsification, trust, sensitivity) take their defaults from ``defaults.toml``
whatever the system.
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from sts_core.derivatives import check_derivatives
from sts_core.description import ProblemDescription
from sts_core.sensitivity import ERROR_CONTROL
from sts_core.systems import BUILTIN_MODELS, BUILTIN_PLUGINS
from sts_core.systems.configuration import ConfigError, Plugin, boolean as _bool, number as _number, read_toml
from sts_core.systems.configuration import vector as _vector  # noqa: F401 (re-exported for plug-ins)
from storage.schema import Schema

DEFAULTS_FILE = "data/defaults.toml"
MAX_CORNER_PARAMS = 16  # 65,536 corner simulations
GENERIC_SECTIONS = ("problem", "integration", "sampling", "falsification", "trust", "sensitivity", "requirement")
QUESTIONS = (("requirement",), ("problem", "system_requirements"))  # asked of the results, not a part of them:
                                                                  # outside the store's identity
MODEL_SYSTEM = "model"  # the system of a configuration that gives a model file


def _read(name: str) -> dict[str, Any]:
    return read_toml("workflow", name)


def _defaults(system: str = "sts") -> dict[str, Any]:
    generic = {k: v for k, v in _read(DEFAULTS_FILE).items() if k in GENERIC_SECTIONS}
    own = plugin_for(system).defaults()
    clash = set(own) & set(GENERIC_SECTIONS)
    if clash:
        raise ConfigError(f"problem.system: the plug-in {system!r} redefines the generic section(s) {sorted(clash)}")
    return {**generic, **own}


def register_plugin(plugin: Plugin) -> None:
    """Make a system available by name, to configuration files of this process and its workers'
    (a worker process must register it too: register at import of the module that defines it)."""
    PLUGINS[plugin.name] = plugin


def _model_build(cfg: dict) -> ProblemDescription:
    from .model_file import ModelFileError, description

    try:
        return description(cfg["problem"]["model"], cfg["model"], rtol=cfg["integration"]["rtol"],
                           atol=cfg["integration"]["atol"])
    except ModelFileError as exc:
        raise _config_error(exc) from None


def _config_error(exc: Exception) -> ConfigError:
    """A model file's mistake as a configuration error: its [model] section's key, or problem.model and the file."""
    return ConfigError(str(exc) if str(exc).startswith("model.") else f"problem.model: {exc}")


def _model_declarations(cfg: dict):
    """The declarations of the configuration's model file (its design variables, traced once per process)."""
    import json

    from .model_file import declarations_of

    model = cfg["problem"]["model"]
    return declarations_of(model["source"], model["file"], json.dumps(dict(cfg["model"]), sort_keys=True))


def _model_space(cfg: dict) -> tuple:
    """A model file's design variables (``design`` and, for a model with the tool's LQR, Q_scale, R_scale, S_scale)."""
    try:
        return _model_declarations(cfg).design
    except Exception as exc:  # the model's own mistake: the configuration's check names it
        raise ConfigError(f"problem.model: {exc}") from None


def _model_design(entry: dict, cfg: dict, folder: Path | None) -> dict[str, dict]:
    """A pool entry of a model-file system: its design variables by value (``KP = 40.0``; a vector one as one
    number or one per entry), each within its declared range; or ``model``, the design's own model file
    (relative to the pool file), in place of the shared one."""
    variables = {v.name: v for v in _model_space(cfg)}
    unknown = sorted(set(entry) - {"model", *variables})
    if unknown:
        raise ValueError(f"{unknown[0]!r}: unknown (a design of this model gives its design variables: "
                         f"{', '.join(variables) or 'it declares none'}; or its own model file: model)")
    out: dict[str, dict] = {}
    if "model" in entry:
        if not isinstance(entry["model"], str):
            raise ValueError(f"model: expected the path of a model file, got {entry['model']!r}")
        path = Path(entry["model"])
        out["problem"] = {"model": str(path if path.is_absolute() or folder is None else folder / path)}
    values = {}
    for name in (k for k in entry if k in variables):
        v, given = variables[name], entry[name]
        vals = given if isinstance(given, list) else [given] * v.size
        if len(vals) != v.size or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in vals):
            raise ValueError(f"{name}: expected a number{f' or {v.size} numbers' if v.size > 1 else ''}, got {given!r}")
        for x, lo, hi in zip(vals, v.lower, v.upper):
            if not lo <= x <= hi:
                raise ValueError(f"{name}: {x:g} lies outside its range [{lo:g}, {hi:g}]")
        values[name] = [float(x) for x in vals] if isinstance(given, list) else float(given)
    if values:
        out["model"] = {"design": {**cfg["model"].get("design", {}), **values}}
    return out


MODEL_PLUGIN = Plugin(MODEL_SYSTEM, lambda: {"model": {}}, _model_build,
                      frozenset({("problem", "model"), ("model", "time"), ("model", "parameters"), ("model", "design")}),
                      design=_model_design, space=_model_space)


def plugin_for(system: str) -> Plugin:
    """The plug-in of ``system``: one registered here, a built-in one (``sts_core.systems``), or a model file's."""
    if system in PLUGINS:
        return PLUGINS[system]
    if system in BUILTIN_PLUGINS:
        PLUGINS[system] = import_module(BUILTIN_PLUGINS[system]).PLUGIN
        return PLUGINS[system]
    if system == MODEL_SYSTEM:
        return MODEL_PLUGIN
    known = sorted({*PLUGINS, *BUILTIN_PLUGINS, *BUILTIN_MODELS})
    raise ConfigError(f"problem.system: unknown system {system!r} (known: {', '.join(known)}; or give "
                      "problem.model, a model file)")


def _resolve_model(problem: dict, base: Path | None) -> None:
    """problem.model (a path, relative to ``base``; or {"file", "source"} as stored) → {"file", "source",
    "equations"}, and problem.system = "model"; a built-in model's name in problem.system likewise."""
    system = problem.get("system")
    if "model" not in problem:
        if system not in BUILTIN_MODELS or system in PLUGINS:
            return
        problem["model"], base = BUILTIN_MODELS[system], None
    elif system not in (None, MODEL_SYSTEM):
        raise ConfigError(f"problem.model: a model file is the system; give problem.system or problem.model, "
                          f"not both (problem.system = {system!r})")
    from .model_file import ModelFileError, identity as model_identity, read  # sympy: only for a model file
    model = problem["model"]
    try:
        if isinstance(model, (str, Path)):
            model = read(model, base)
        elif not (isinstance(model, dict) and isinstance(model.get("file"), str)
                  and isinstance(model.get("source"), str)):
            raise ConfigError(f"problem.model: expected the path of a model file, got {model!r}")
        identity = model_identity(model["source"], model["file"])
    except ModelFileError as exc:
        raise _config_error(exc) from None
    if "equations" in model and model["equations"] != identity:
        raise ConfigError(f"problem.model: the stored equations {model['equations']} are not those of the stored "
                          f"source ({identity}); the configuration was edited")
    problem["system"], problem["model"] = MODEL_SYSTEM, {"file": model["file"], "source": model["source"],
                                                         "equations": identity}


def _merge(defaults: dict, user: dict, where: str = "", optional: frozenset = frozenset()) -> dict:
    out = copy.deepcopy(defaults)
    for key, value in user.items():
        name = f"{where}{key}"
        section = where.rstrip(".")
        if isinstance(defaults.get(key), dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{name}: expected a [{name}] table, got {value!r}")
            out[key] = _merge(defaults[key], value, f"{name}.", optional)
        elif key in defaults or (section, key) in optional:
            out[key] = value
        else:
            known = sorted(set(defaults) | {k for s, k in optional if s == section})
            raise ConfigError(f"{name}: unknown key (known here: {', '.join(known)})")
    return out


def read_toml_file(path: str | Path, what: str, error: type[Exception]) -> dict:
    """The TOML file at ``path`` (a ``what``: configuration, pool, search); ``error`` in one line naming the
    file when it cannot be read, is not UTF-8 text or not TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a UTF-8 text file (a {what} is TOML)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None


def package_version() -> str:
    """The installed sts-reach's version ("unknown" from a source tree without metadata)."""
    try:
        return version("sts-reach")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True, eq=False)
class RunConfig:
    """A validated run configuration. ``data`` is the complete, canonical dictionary."""

    data: dict

    @classmethod
    def from_dict(cls, user: dict | None = None, base: str | Path | None = None, describe: bool = True,
                  **overrides: Any) -> "RunConfig":
        """The configuration of ``user`` (TOML sections) with ``overrides`` ("section.key": value, None
        ignored) on top; ``base``: the folder a model file's path is relative to (the TOML's). ``describe``
        False: the keys checked, the problem description (the system's own checks, for STS the Riccati
        solve) built where it is first used, as a search's designs are, on the workers."""
        user = copy.deepcopy(user or {})
        if "problem" in user and not isinstance(user["problem"], dict):
            raise ConfigError(f"problem: expected a [problem] table, got {user['problem']!r}")
        problem = user.setdefault("problem", {})
        if overrides.get("problem.model") is not None:
            problem.pop("system", None)
            problem["model"] = overrides.pop("problem.model")
        overrides.pop("problem.model", None)
        _resolve_model(problem, Path(base) if base is not None else None)
        system = problem.get("system", "sts")
        if not isinstance(system, str):
            raise ConfigError(f"problem.system: expected the name of a system, got {system!r}")
        optional = plugin_for(system).optional
        cfg = _merge(_defaults(system), user, optional=optional)
        for dotted, value in overrides.items():
            if value is None:
                continue
            section, key = dotted.split(".")
            cfg = _merge(cfg, {section: {key: value}}, optional=optional)
        cfg, description = _validate(cfg, describe)
        config = cls(cfg)
        if description is not None:
            config.__dict__["description"] = description  # built once, by the validation (cached_property's slot)
            config.__dict__["requirements"] = _requirements(cfg, description)  # every mistake before any work
        return config

    @classmethod
    def from_file(cls, path: str | Path | None = None, describe: bool = True, **overrides: Any) -> "RunConfig":
        if path is None:
            return cls.from_dict(None, describe=describe, **overrides)
        return cls.from_dict(read_toml_file(path, "configuration", ConfigError), base=Path(path).parent,
                             describe=describe, **overrides)

    def to_json(self) -> str:
        return json.dumps(self.data, sort_keys=True, separators=(",", ":"))

    @property
    def identity(self) -> dict:
        """The configuration without its questions (the requirements): what the store's data depend on,
        kept in its root attributes."""
        out = copy.deepcopy(self.data)
        for path in QUESTIONS:
            table = out
            for key in path[:-1]:
                table = table[key]
            table.pop(path[-1], None)
        return out

    @property
    def hash(self) -> str:
        """The store's identity: the sha256 of the canonical JSON of :attr:`identity`, a model file counted by
        its equations (the hash of :mod:`sts_core.modelling`), not by its text or its path."""
        data = self.identity
        if "model" in data["problem"]:
            data = {**data, "problem": {**data["problem"], "model": {"equations": data["problem"]["model"]["equations"]}}}
        return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]

    @property
    def run_key(self) -> str:
        """The whole configuration, its questions included (a model file by its source), with the sts-reach
        version: what was answered and drawn for it is this run's (:mod:`workflow.run.finished`)."""
        return hashlib.sha256(f"{package_version()}\n{self.to_json()}".encode()).hexdigest()[:16]

    def __getitem__(self, section: str) -> dict:
        return self.data[section]

    @property
    def system(self) -> str:
        return self.data["problem"]["system"]

    @cached_property
    def description(self) -> ProblemDescription:
        """The problem description every phase above the engine derives from."""
        return plugin_for(self.system).build(self.data)

    @cached_property
    def requirements(self) -> tuple["Requirement", ...]:  # noqa: F821
        """The requirements answered for this run: the system's own with the configuration's added
        (:func:`sts_core.requirements.merge_specs`), each checked against the description."""
        return _requirements(self.data, self.description)

    @property
    def requirement_names(self) -> tuple[str, ...]:
        """The names of :attr:`requirements`; for a model file read from its declarations, without building its
        problem (its LQR design, its kernels): what a pool's default metrics need before its designs are checked."""
        if self.system != MODEL_SYSTEM or "requirements" in self.__dict__:
            return tuple(r.name for r in self.requirements)
        from sts_core.requirements import merge_specs

        from .model_file import declarations_of

        model = self.data["problem"]["model"]
        shipped = (declarations_of(model["source"], model["file"], json.dumps(self.data["model"], sort_keys=True))
                   .requirements if self.data["problem"]["system_requirements"] else ())
        return tuple(spec.get("name") for spec, _ in merge_specs(shipped, self.data["requirement"]))

    @property
    def requirements_key(self) -> str:
        """A hash of the requirements as resolved: the ``requirements`` group answers these."""
        from sts_core.requirements import Requirement  # noqa: F401

        text = json.dumps([r.to_dict() for r in self.requirements], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @cached_property
    def problem(self) -> "STSProblem":  # noqa: F821
        """The STS problem (only for the ``sts`` system)."""
        if self.system != "sts":
            raise ConfigError(f"problem.system: {self.system!r} is not the STS model")
        from sts_core.systems.sts.configuration import problem_from_config

        return problem_from_config(self.data)

    @property
    def box(self) -> "ParameterBox":  # noqa: F821
        return self.description.box

    @cached_property
    def schema(self) -> Schema:
        return Schema(self.description)


def _requirements(cfg: dict, description: ProblemDescription) -> tuple:
    """The run's requirements checked against ``description``: ConfigError with every mistake, a line each."""
    from sts_core.requirements import RequirementError, merge_specs, parse_requirements

    shipped = description.requirements if cfg["problem"]["system_requirements"] else ()
    try:
        return parse_requirements(merge_specs(shipped, cfg["requirement"]), description)
    except RequirementError as exc:
        raise ConfigError(str(exc)) from None


def _validate(cfg: dict, describe: bool = True) -> tuple[dict, ProblemDescription | None]:
    _bool(cfg, "problem", "system_requirements")
    reqs = cfg["requirement"]
    if isinstance(reqs, dict):
        raise ConfigError("requirement: write each requirement as a [[requirement]] table (an array of tables), "
                          "not [requirement]")
    if not isinstance(reqs, list) or not all(isinstance(r, dict) for r in reqs):
        raise ConfigError(f"requirement: expected [[requirement]] tables, got {reqs!r}")
    s = cfg["sampling"]
    _number(cfg, "sampling", "samples", integer=True, minimum=2)
    _number(cfg, "sampling", "validation_samples", integer=True, minimum=0)
    _number(cfg, "sampling", "chunk_size", integer=True, minimum=1)
    _number(cfg, "sampling", "simulation_chunk_size", integer=True, minimum=1)
    for key in ("seed", "validation_seed"):
        _number(cfg, "sampling", key, integer=True, minimum=0)
    if s["seed"] == s["validation_seed"]:
        raise ConfigError("sampling.validation_seed: must differ from sampling.seed (P_s must be drawn independently of P_b)")
    _bool(cfg, "sampling", "corners")
    f = cfg["falsification"]
    _bool(cfg, "falsification", "enabled")
    for key in ("starts", "max_iterations", "max_calls", "segment_points", "max_points"):
        _number(cfg, "falsification", key, integer=True, minimum=1)
    _number(cfg, "falsification", "max_rounds", integer=True, minimum=0)  # 0: check only, never confirmed
    beta = _number(cfg, "trust", "beta", positive=True)
    if beta >= 1:
        raise ConfigError(f"trust.beta: the holdout confidence parameter must lie in (0, 1), got {beta!r}")
    _number(cfg, "trust", "rtol", minimum=0)
    _number(cfg, "trust", "atol", minimum=0)
    _bool(cfg, "trust", "convergence")
    if _bool(cfg, "trust", "guaranteed") and cfg["problem"]["system"] != "sts":
        raise ConfigError(f"trust.guaranteed: the sound bound has an interval model of the STS system only, "
                          f"not of {cfg['problem']['system']!r}")
    _number(cfg, "trust", "guaranteed_max_step", positive=True)
    _number(cfg, "falsification", "seed", integer=True, minimum=0)
    _bool(cfg, "sensitivity", "enabled")
    if _number(cfg, "sensitivity", "collinearity_threshold") <= 1:
        raise ConfigError("sensitivity.collinearity_threshold: a collinearity index is at least 1, so the threshold "
                          f"must exceed 1, got {cfg['sensitivity']['collinearity_threshold']!r}")
    if cfg["integration"]["method"] not in ("dop853", "dopri5"):
        raise ConfigError(f"integration.method: expected \"dop853\" or \"dopri5\", got {cfg['integration']['method']!r}")
    for key in ("rtol", "atol"):
        _number(cfg, "integration", key, positive=True)
    if cfg["integration"]["error_control"] not in ERROR_CONTROL:
        raise ConfigError(f"integration.error_control: expected one of {', '.join(map(repr, ERROR_CONTROL))}, got "
                          f"{cfg['integration']['error_control']!r}")
    if not describe:
        return cfg, None
    description = plugin_for(cfg["problem"]["system"]).build(cfg)  # every model-side check, naming its key
    try:  # a hand-written Jacobian or sensitivity map with a wrong entry, before any work (a model file's are
        # derived exactly; central differences across a kink of its `where` would refuse them wrongly)
        if cfg["problem"]["system"] != MODEL_SYSTEM:
            check_derivatives(description)
    except ValueError as exc:
        raise ConfigError(f"problem.system: {cfg['problem']['system']!r}: {exc}") from None
    n_p = len(description.parameters)
    if cfg["sampling"]["corners"] and n_p > MAX_CORNER_PARAMS:
        raise ConfigError(f"sampling.corners: the box of {n_p} parameters has 2^{n_p} corners; simulating them is "
                          f"offered up to {MAX_CORNER_PARAMS} parameters (set corners = false)")
    return cfg, description


PLUGINS: dict[str, Plugin] = {}  # registered in this process (register_plugin), and the built-in ones once used


DERIVED_GROUPS = ("bounds", "convergence", "falsified", "sensitivity", "requirements", "guaranteed")  # from the samples


def sample_groups(config: RunConfig) -> list[str]:
    """The groups of sampled trajectories that the configuration asks for: P_b, and P_s and the corners if on."""
    s = config["sampling"]
    return ["samples"] + (["validation"] if s["validation_samples"] else []) + (["corners"] if s["corners"] else [])


def derived_groups_wanted(config: RunConfig, requirements: bool | None = None) -> list[str]:
    """The groups after the integrations that the configuration asks for, in the order they are written
    (``requirements``: whether it asks any, when known without building the description)."""
    if requirements is None:
        requirements = bool(getattr(config, "requirements", ()))
    on = {"convergence": config["trust"]["convergence"], "falsified": config["falsification"]["enabled"],
          "sensitivity": config["sensitivity"]["enabled"], "requirements": requirements,
          "guaranteed": config["trust"]["guaranteed"]}
    return ["bounds", *[g for g in DERIVED_GROUPS[1:] if on[g]]]
