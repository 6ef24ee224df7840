"""What a system plugs into a run's configuration: its TOML sections with their defaults, how they build
its :class:`~sts_core.description.ProblemDescription`, and the checks every section's values pass (each
mistake a :class:`ConfigError` naming the key). A system keeps this next to itself
(``sts_core/systems/sts/configuration.py``); the workflow only reads it."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..description import ProblemDescription


class ConfigError(ValueError):
    """A configuration key is unknown or its value is bad ("section.key: why")."""


@dataclass(frozen=True)
class Plugin:
    """A system: ``defaults()`` → its own TOML sections with their default values, and
    ``build(cfg) -> ProblemDescription`` from the whole validated configuration (raising ConfigError
    naming the key). ``optional``: (section, key) allowed without a default. ``design``: for
    ``sts-reach compare``, a pool entry → overrides of this plug-in's sections ({section: {key: value}}),
    raising ValueError("key: why"); ``generate``: [generate] → pool entries; ``space``: for ``sts-reach tune``,
    the system's design variables (:class:`~sts_core.modelling.declarations.DesignVariable`, which its pool entries
    take by name) from the configuration; ``references``: the designs a search is measured against, the first
    its baseline (pool entries; default: the nominal design)."""

    name: str
    defaults: Callable[[], dict[str, dict]]
    build: Callable[[dict], ProblemDescription]
    optional: frozenset[tuple[str, str]] = frozenset()
    design: Callable[[dict, dict, Path | None], dict[str, dict]] | None = None
    generate: Callable[[dict], list[dict]] | None = None
    space: Callable[[dict], tuple] | None = None
    references: Callable[[dict], list[dict]] = lambda cfg: [{"name": "nominal"}]


def read_toml(package: str, name: str) -> dict[str, Any]:
    """A TOML file of a package's data (the defaults of a system's sections)."""
    with resources.files(package).joinpath(name).open("rb") as fh:
        return tomllib.load(fh)


def number(cfg: dict, section: str, key: str, *, positive: bool = False, integer: bool = False,
           minimum: float | None = None) -> float:
    """cfg[section][key] as a finite number (whole, positive, at least ``minimum``), else ConfigError."""
    value = cfg[section][key]
    name = f"{section}.{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    if not np.isfinite(value):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(f"{name}: expected a whole number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{name}: must be positive, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name}: must be at least {minimum}, got {value!r}")
    return int(value) if integer else float(value)


def vector(cfg: dict, section: str, key: str, n: int) -> list[float]:
    """cfg[section][key] as a list of ``n`` numbers, else ConfigError."""
    value = cfg[section][key]
    name = f"{section}.{key}"
    if not isinstance(value, list) or len(value) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ConfigError(f"{name}: expected a list of {n} numbers, got {value!r}")
    return [float(v) for v in value]


def boolean(cfg: dict, section: str, key: str) -> bool:
    value = cfg[section][key]
    if not isinstance(value, bool):
        raise ConfigError(f"{section}.{key}: expected true or false, got {value!r}")
    return value
