"""``sts-reach tune``: a search over a system's design variables for the most robust controller by its
reachable set, screened cheaply and confirmed in full.

The search space is a box of the system's design variables (its plug-in's ``space``: for the STS system one
factor per diagonal entry of the LQR's Q, R and S, and W_u of the allocation; for a model file its ``design``
constants and, with the LQR designed by the tool, its Q_scale, R_scale and S_scale), each range log-uniform
(positive ranges, by default) or uniform; ``budget.designs`` points of a scrambled Sobol' sequence in it
(nested: a larger budget keeps the first points) are the designs, measured against the system's reference
designs (the paper's and the authors' TCST controller for STS; the nominal design of a model file).

- **Screen**: every design at ``fidelity.screen`` samples of P_b, the sampled bounds and Proposition 1
  only (no validation set, corners, refinement or sensitivity analysis), scored as ``sts-reach compare``
  scores (its metrics, normalised by the baseline design's at the same fidelity).
- **Promote**: successive halving: the best ``fidelity.keep`` of them re-analysed at each of
  ``fidelity.rungs`` sample counts, and cut again.
- **Local search** (``local.evaluations`` > 0): Nelder–Mead in the log-factors from each of the ``local.starts``
  best promoted designs, at the screen's fidelity, the searches' points of each round evaluated as one batch.
- **Confirm**: the best ``fidelity.finalists``, beside the reference designs (always), with the shared run
  configuration: 500 + 500 samples, the corners, the refinement and the
  holdout bound — the analysis of ``sts-reach run`` — ranked as ``sts-reach compare`` ranks.

Every evaluation is a design of the comparison's store layout (``designs/<configuration hash>``): each
stage's integrations go to the cluster as one batch, a killed search resumes where it stopped, and a
larger budget computes the new designs only. The store's root groups: ``screen`` (every design: its design
variables' values and its score at each stage) and, from the confirmation, ``bounds``, ``hull`` and ``ranking``.
"""

from __future__ import annotations

import copy
import json
import math
import threading
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np

from storage.lock import RunLock
from storage.store import write_group

from ..config import ConfigError, RunConfig, plugin_for, read_toml_file
from .compare import (ComparisonRecord, analyse_designs, analyse_each_design, design_bounds, open_comparison, scores,
                      write_comparison)
from .pool import Pool, PoolError, pool_from_tables

SEARCH_FILE = "data/search.toml"
TUNE_KIND = "sts-reach tune"
ROOT_GROUPS = ("screen", "bounds", "hull", "ranking")
TOP_KEYS = ("space", "budget", "fidelity", "local", "run", "metric", "compare")
SCREEN = {"sampling": {"validation_samples": 0, "corners": False}, "falsification": {"enabled": False},
          "trust": {"convergence": False}, "sensitivity": {"enabled": False}}
SCALES = ("log", "linear")


class SearchError(PoolError):
    """A search file is not valid: the message names the key."""


@dataclass(frozen=True)
class Dimension:
    """One searched entry of a design variable (:class:`~sts_core.modelling.declarations.DesignVariable`): its
    range in the variable's own units, sampled log-uniformly or uniformly."""

    variable: str
    index: int
    size: int
    low: float
    high: float
    scale: str

    @property
    def label(self) -> str:
        return self.variable if self.size == 1 else f"{self.variable}[{self.index}]"

    def value(self, u: float) -> float:
        """The value at u ∈ [0, 1] (the local search reaches the cube's faces), within [low, high]: at u = 1 the
        power's rounding gave 40.00000000000001 of a range [2, 40], which the pool refused."""
        if self.scale == "log":
            v = 10 ** (math.log10(self.low) + (math.log10(self.high) - math.log10(self.low)) * u)
        else:
            v = self.low + (self.high - self.low) * u
        return float(min(max(v, self.low), self.high))


@dataclass(frozen=True)
class Search:
    """A validated search: the space (``space``, as given; ``dimensions`` once resolved against the system's
    design variables, with the ``references`` every stage is measured against, the first its baseline), the
    budget, the fidelity ladder, the local search, and the pool tables (run, metrics, compare) every stage
    shares."""

    space: dict
    designs: int
    seed: int
    screen: int
    rungs: tuple[int, ...]
    keep: float
    finalists: int
    local: int
    tables: dict  # the pool's [run], [[metric]] and [compare]
    source: str = ""
    folder: Path | None = None
    dimensions: tuple[Dimension, ...] = ()
    references: tuple[dict, ...] = ()
    nominal: dict = field(default_factory=dict)  # each searched variable's nominal value (the baseline's)
    local_starts: int = 2  # Nelder–Mead searches side by side, from the best designs so far

    @property
    def labels(self) -> list[str]:
        """One name per searched entry: ``KP``; ``Q_scale[0]`` … for a variable of several entries."""
        return [d.label for d in self.dimensions]

    @property
    def reference_names(self) -> tuple[str, ...]:
        return tuple(r["name"] for r in self.references)

    def points(self, n: int | None = None) -> np.ndarray:
        """The first ``n`` (default: the budget) points of the scrambled Sobol' sequence, in [0, 1)^d."""
        from scipy.stats import qmc

        n = self.designs if n is None else n
        d = len(self.dimensions)
        m = max(0, math.ceil(math.log2(max(n, 1))))
        return qmc.Sobol(d=d, scramble=True, rng=np.random.default_rng(self.seed)).random_base2(m)[:n]

    def entry(self, u: np.ndarray, name: str) -> dict:
        """The pool entry of the point u: each searched variable's value (a list for one of several entries)."""
        entry: dict[str, Any] = {"name": name}
        for dim, x in zip(self.dimensions, u):
            value = dim.value(x)
            if dim.size == 1:
                entry[dim.variable] = value
            else:
                entry.setdefault(dim.variable, []).append(value)
        return entry

    def values(self, entry: dict) -> list[float]:
        """The searched values of a pool entry, in the order of :attr:`labels` (NaN for a variable it leaves out)."""
        out = []
        for dim in self.dimensions:
            v = entry.get(dim.variable, np.nan)
            out.append(float(v[dim.index] if isinstance(v, list) else v))
        return out


def _ranges(key: str, value: Any, n: int, where: str) -> list[tuple[float, float]]:
    pairs = [value] * n if (isinstance(value, list) and len(value) == 2 and
                            all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)) else value
    if not isinstance(pairs, list) or len(pairs) != n:
        raise SearchError(f"{where}: space.{key}: expected [low, high]" + (f" or {n} such pairs" if n > 1 else "")
                          + f", got {value!r}")
    out = []
    for j, r in enumerate(pairs):
        at = f"{where}: space.{key}" + (f"[{j}]" if n > 1 else "")
        if not (isinstance(r, list) and len(r) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          for v in r)):
            raise SearchError(f"{at}: expected [low, high], got {r!r}")
        lo, hi = float(r[0]), float(r[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SearchError(f"{at}: the range must be finite, got {r!r}")
        if lo >= hi:
            raise SearchError(f"{at}: an empty range [{lo:g}, {hi:g}] (low must be below high)")
        out.append((lo, hi))
    return out


def resolve_search(search: Search, base: RunConfig | None = None, overrides: dict | None = None) -> Search:
    """``search`` with its space checked against the system's design variables (the plug-in's ``space``) and
    its reference designs: every mistake of the space at once, each its own line naming the key."""
    from dataclasses import replace

    run = copy.deepcopy(base.data if isinstance(base, RunConfig) else {})
    for section, table in search.tables.get("run", {}).items():
        if not isinstance(table, dict):
            raise SearchError(f"{search.source}: run.{section}: expected a table")
        run.setdefault(section, {}).update(table)
    try:
        shared = RunConfig.from_dict(run, base=search.folder, describe=False, **(overrides or {}))
    except ConfigError as exc:
        raise SearchError("\n".join(f"{search.source}: run.{line}" for line in str(exc).splitlines())) from None
    plugin = plugin_for(shared.system)
    variables = {v.name: v for v in (plugin.space(shared.data) if plugin.space is not None else ())}
    where, raw = search.source, dict(search.space)
    default_scale = raw.pop("scale", None)
    errors = []
    if default_scale is not None and default_scale not in SCALES:
        errors.append(f"{where}: space.scale: expected \"log\" or \"linear\", got {default_scale!r}")
    for key in raw:
        if key not in variables:
            errors.append(f"{where}: space.{key}: unknown (the system's design variables: "
                          f"{', '.join(variables) or 'none'})")
    if not raw and not errors:
        errors.append(f"{where}: space: give the range of at least one of the system's design variables "
                      f"({', '.join(variables) or 'it declares none'})")
    dims = []
    for key, value in raw.items():
        if key not in variables:
            continue
        var, scale = variables[key], default_scale
        if isinstance(value, dict):
            extra = sorted(set(value) - {"range", "scale"})
            if extra or "range" not in value:
                errors.append(f"{where}: space.{key}: expected [low, high] or {{ range = [low, high], scale = "
                              f"\"log\" | \"linear\" }}, got {value!r}")
                continue
            scale, value = value.get("scale", scale), value["range"]
            if scale not in SCALES:
                errors.append(f"{where}: space.{key}.scale: expected \"log\" or \"linear\", got {scale!r}")
                continue
        try:
            ranges = _ranges(key, value, var.size, where)
        except SearchError as exc:
            errors.append(str(exc))
            continue
        for j, (lo, hi) in enumerate(ranges):
            how = scale or ("log" if lo > 0 else "linear")
            at = f"{where}: space.{key}" + (f"[{j}]" if var.size > 1 else "")
            if how == "log" and lo <= 0:
                errors.append(f"{at}: a log-uniform range must be positive, got [{lo:g}, {hi:g}] "
                              "(a weight is positive; or scale = \"linear\")")
            elif var.kind == "lqr" and lo <= 0:
                errors.append(f"{at}: the factors must be positive and finite (a weight is positive), got "
                              f"[{lo:g}, {hi:g}]")
            else:
                dims.append(Dimension(key, j, var.size, lo, hi, how))
    if errors:
        raise SearchError("\n".join(errors))
    nominal = {k: (list(variables[k].nominal) if variables[k].size > 1 else variables[k].nominal[0]) for k in raw}
    return replace(search, dimensions=tuple(dims), references=tuple(plugin.references(shared.data)), nominal=nominal)


def _integer(table: dict, section: str, key: str, default: int, minimum: int, where: str) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SearchError(f"{where}: {section}.{key}: expected a whole number of at least {minimum}, got {value!r}")
    return value


def search_from_tables(raw: dict, where: str = "the search", folder: Path | None = None) -> Search:
    """A search from its TOML tables, every mistake a SearchError naming the key."""
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise SearchError(f"{where}: key {unknown[0]!r}: unknown (known: {', '.join(TOP_KEYS)})")
    for key in ("space", "budget", "fidelity", "local", "run", "compare"):
        if key in raw and not isinstance(raw[key], dict):
            raise SearchError(f"{where}: {key}: expected a [{key}] table, got {raw[key]!r}")
    space = copy.deepcopy(raw.get("space", {}))  # checked against the system's design variables: resolve_search
    budget, fidelity, local = raw.get("budget", {}), raw.get("fidelity", {}), raw.get("local", {})
    for section, table, keys in (("budget", budget, ("designs", "seed")),
                                 ("fidelity", fidelity, ("screen", "rungs", "keep", "finalists")),
                                 ("local", local, ("evaluations", "starts"))):
        extra = sorted(set(table) - set(keys))
        if extra:
            raise SearchError(f"{where}: {section}.{extra[0]}: unknown key (known: {', '.join(keys)})")
    designs = _integer(budget, "budget", "designs", 128, 1, where)
    seed = _integer(budget, "budget", "seed", 0, 0, where)
    screen = _integer(fidelity, "fidelity", "screen", 50, 2, where)
    rungs = fidelity.get("rungs", [100, 200])
    if not isinstance(rungs, list) or any(isinstance(r, bool) or not isinstance(r, int) or r < 2 for r in rungs):
        raise SearchError(f"{where}: fidelity.rungs: expected a list of sample counts of at least 2, got {rungs!r}")
    if any(b <= a for a, b in zip([screen, *rungs], rungs)):
        raise SearchError(f"{where}: fidelity.rungs: each rung needs more samples than the one before "
                          f"(screen {screen}, rungs {rungs})")
    keep = fidelity.get("keep", 0.5)
    if isinstance(keep, bool) or not isinstance(keep, (int, float)) or not 0 < keep < 1:
        raise SearchError(f"{where}: fidelity.keep: the fraction promoted at each rung, in (0, 1), got {keep!r}")
    finalists = _integer(fidelity, "fidelity", "finalists", 3, 1, where)
    evaluations = _integer(local, "local", "evaluations", 0, 0, where)
    starts = _integer(local, "local", "starts", 2, 1, where)
    tables = {k: copy.deepcopy(raw[k]) for k in ("run", "metric", "compare") if k in raw}
    return Search(space, designs, seed, screen, tuple(rungs), float(keep), finalists, evaluations, tables, where,
                  folder, local_starts=starts)


def load_search(path: str | Path | None = None) -> Search:
    """The search at ``path`` (default: the shipped one, ``workflow/data/search.toml``)."""
    if path is None:
        with resources.files("workflow").joinpath(SEARCH_FILE).open("rb") as fh:
            return search_from_tables(tomllib.load(fh), "the default search")
    path = Path(path)
    return search_from_tables(read_toml_file(path, "search", SearchError), str(path), path.parent)


@dataclass
class TuneRecord:
    """What a search did: per stage, the designs evaluated, the wall time and the work; the finalists."""

    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    finalists: list[str] = field(default_factory=list)
    confirm: ComparisonRecord | None = None
    scores: dict[str, float] = field(default_factory=dict)  # the confirmed scores (NaN: failed)
    confirmed: dict[str, bool] = field(default_factory=dict)  # the confirmed designs' bounds hold every known one

    references: tuple[str, ...] = ()

    @property
    def best(self) -> str:
        """The best confirmed searched design against the references, as one phrase."""
        refs = self.references
        ok = [n for n in self.finalists if np.isfinite(self.scores.get(n, np.nan))]
        if not ok:
            return "none"
        b = min(ok, key=lambda n: self.scores[n])
        return (f"{b} (score {self.scores[b]:.4g}, bounds {'confirmed' if self.confirmed[b] else 'NOT confirmed'}; "
                + ", ".join(f"{r} {self.scores[r]:.4g}" for r in refs if r in self.scores) + ")")


def _stage_pool(search: Search, entries: list[dict], run: dict, base: RunConfig | None,
                overrides: dict | None, describe: bool = False) -> Pool:
    """A pool of ``entries`` at the stage's run configuration (the shared one with ``run`` on top); each
    design's problem built where it is analysed unless ``describe``."""
    tables = copy.deepcopy(search.tables)
    shared = tables.setdefault("run", {})
    for section, table in run.items():
        shared.setdefault(section, {}).update(table)
    tables["design"] = entries
    tables.setdefault("compare", {})["baseline"] = search.reference_names[0]
    return pool_from_tables(tables, search.source, search.folder, base, overrides, describe=describe)


def _evaluate(pool: Pool, root: Path, executor, log, label: str, record: TuneRecord) -> dict[str, float]:
    """Analyse the stage's designs (one batch) and their scores: name → score (NaN for a failed design)."""
    start = time.perf_counter()
    comparison = ComparisonRecord()
    stores = analyse_each_design(pool, root, executor, comparison, lambda m: log(f"{label}: {m}"))
    names = list(pool.names)
    result = scores(pool, names, design_bounds(pool, stores, comparison))
    score = result["score"]
    failed = {n: comparison.designs[n]["reason"] for n in names if comparison.designs[n]["status"] != "analysed"}
    record.stages[label] = {
        "designs": names, "keys": {n: comparison.designs[n]["key"] for n in names},
        "score": dict(zip(names, (None if not np.isfinite(v) else float(v) for v in score))), "failed": failed,
        "metric": {n: [None if not np.isfinite(v) else float(v) for v in row] for n, row in zip(names, result["metric"])},
        "groups": result["groups"], "group_score": {n: [None if not np.isfinite(v) else float(v) for v in row]
                                                    for n, row in zip(names, result["group_score"])},
        "seconds": round(time.perf_counter() - start, 3),
        "computed_chunks": {n: sum(comparison.designs[n].get("computed_chunks", {}).values()) for n in names}}
    log(f"{label}: {len(names)} designs in {record.stages[label]['seconds']:.1f} s"
        + (f", {len(failed)} failed" if failed else ""))
    return dict(zip(names, score))


def _best(score: dict[str, float], k: int, exclude: tuple[str, ...] = ()) -> list[str]:
    """The ``k`` lowest finite scores' names (ties by name), references excluded."""
    ok = sorted((v, n) for n, v in score.items() if np.isfinite(v) and n not in exclude)
    return [n for _, n in ok[:k]]


def check_search(search: Search, base: RunConfig | None = None, overrides: dict | None = None) -> Pool:
    """Every design of the search's screen made as the search makes them (each mistake a SearchError or
    PoolError naming the design and the key), and nothing computed: the screen's pool."""
    if not search.dimensions:
        search = resolve_search(search, base, overrides)
    _stage_pool(search, list(search.references), SCREEN, base, overrides)
    entries = [search.entry(u, f"d{k:04d}") for k, u in enumerate(search.points())]
    fidelity = {**SCREEN, "sampling": {**SCREEN["sampling"], "samples": search.screen}}
    return _stage_pool(search, [*search.references, *entries], fidelity, base, overrides)


def run_tune(search: Search, path: str | Path, executor, log: Callable[[str], None] = print, quiet_executor=None,
             base: RunConfig | None = None, overrides: dict | None = None) -> TuneRecord:
    """The search of the module docstring into the store at ``path`` (resumed where it stopped)."""
    if not search.dimensions:
        search = resolve_search(search, base, overrides)
    references = search.references
    refs = search.reference_names
    record = TuneRecord(references=refs)
    entries = {f"d{k:04d}": search.entry(u, f"d{k:04d}") for k, u in enumerate(search.points())}
    # every mistake before the store exists: the [run] section as the confirmation takes it (the screen's
    # fidelity overrides its sample counts), then every design
    screen = check_search(search, base, overrides)
    root = open_comparison(path, kind=TUNE_KIND)
    with RunLock(root):
        score = _evaluate(screen, root, executor, log, f"screen (N = {search.screen})", record)
        alive = _best(score, len(score), refs)
        for n in search.rungs:
            alive = alive[:max(search.finalists, math.ceil(search.keep * len(alive)))]
            fidelity = {**SCREEN, "sampling": {**SCREEN["sampling"], "samples": n}}
            score = _evaluate(_stage_pool(search, [*references, *(entries[a] for a in alive)], fidelity, base,
                                          overrides), root, executor, log, f"rung (N = {n})", record)
            alive = _best(score, len(alive), refs)
        if search.local:
            alive = _local_search(search, entries, alive, root, executor, log, quiet_executor, record, base, overrides)
        record.finalists = alive[:search.finalists]
        confirm = _stage_pool(search, [*references, *(entries[a] for a in record.finalists)], {}, base, overrides,
                              describe=True)
        record.confirm = ComparisonRecord()
        start = time.perf_counter()
        stores = analyse_designs(confirm, root, executor, record.confirm, lambda m: log(f"confirm: {m}"),
                                 quiet_executor)
        write_comparison(confirm, root, stores, record.confirm, executor)
        record.confirm.phase("confirm", start)
        import xarray as xr

        ranking = xr.open_zarr(root, group="ranking", consolidated=False, chunks=None).load()
        for c, v, ok in zip(ranking["controller"].values, ranking["score"].values, ranking["confirmed"].values):
            record.scores[str(c)], record.confirmed[str(c)] = float(v), bool(ok == 1)
        _write_screen(search, entries, record, root, confirm)
    return record


class _Rounds:
    """Searches running in threads, each asking for one evaluation at a time; the caller answers, in one batch,
    every search still running once each of them waits (so a round's designs are a function of the searches alone,
    not of the threads' timing)."""

    def __init__(self, n: int):
        self.cond = threading.Condition()
        self.running, self.asked, self.answers = set(range(n)), {}, {}
        self.error: BaseException | None = None
        self.closed = False

    def ask(self, j: int, u: np.ndarray) -> float:
        with self.cond:
            self.asked[j] = u
            self.cond.notify_all()
            self.cond.wait_for(lambda: j in self.answers or self.closed)
            if j not in self.answers:
                raise RuntimeError("the local search was stopped")
            return self.answers.pop(j)

    def finish(self, j: int, error: BaseException | None = None) -> None:
        with self.cond:
            self.running.discard(j)
            self.error = self.error or error
            self.cond.notify_all()

    def requests(self) -> dict[int, np.ndarray]:
        """Search → the point it asks, once every running search asks; {} when all have finished."""
        with self.cond:
            self.cond.wait_for(lambda: set(self.asked) == self.running)
            if self.error is not None:
                raise self.error
            out, self.asked = self.asked, {}
            return out

    def answer(self, scores: dict[int, float]) -> None:
        with self.cond:
            self.answers.update(scores)
            self.cond.notify_all()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


def _local_search(search: Search, entries: dict[str, dict], alive: list[str], root: Path, executor, log, quiet,
                  record: TuneRecord, base, overrides) -> list[str]:
    """Nelder–Mead over the unit cube of the search (log-factors) from each of the ``local.starts`` best designs so
    far, the evaluations split between them; each round, the point every search asks is evaluated in one batch (a
    design at the screen's fidelity, its score normalised by the baseline's there, which the screen computed), so
    that the cluster's workers share them. The designs found join the ranking by that score."""
    from scipy.optimize import minimize

    if not alive:
        return alive
    fidelity = {**SCREEN, "sampling": {**SCREEN["sampling"], "samples": search.screen}}
    screened = record.stages[f"screen (N = {search.screen})"]["score"]
    starts = alive[:min(search.local_starts, search.local)]
    budgets = [search.local // len(starts) + (j < search.local % len(starts)) for j in range(len(starts))]
    rounds = _Rounds(len(starts))

    def run(j: int) -> None:
        x0 = search.points()[int(starts[j][1:])]
        seen = {tuple(x0): screened[starts[j]]}  # the start is a screened design: not evaluated again
        spent = 0

        def f(u: np.ndarray) -> float:
            nonlocal spent
            u = np.clip(u, 0.0, 1.0)
            if tuple(u) in seen:
                return seen[tuple(u)]
            if spent == budgets[j]:  # the budget spent (scipy may ask once more)
                return 1e9
            spent += 1
            score = rounds.ask(j, u)
            seen[tuple(u)] = score if np.isfinite(score) else 1e9
            return seen[tuple(u)]

        try:
            minimize(f, x0, method="Nelder-Mead", options={"maxfev": budgets[j] + 1})  # the start counts
        except BaseException as exc:  # noqa: BLE001: re-raised by the caller's thread
            rounds.finish(j, exc)
        else:
            rounds.finish(j)

    threads = [threading.Thread(target=run, args=(j,), daemon=True) for j in range(len(starts))]
    for t in threads:
        t.start()
    found: dict[str, float] = {}
    try:
        while asked := rounds.requests():
            names = {j: f"nm{len(found) + k:03d}" for k, j in enumerate(sorted(asked))}
            for j, name in names.items():
                entries[name] = search.entry(asked[j], name)
            score = _evaluate(_stage_pool(search, [search.references[0], *(entries[n] for n in names.values())],
                                          fidelity, base, overrides), root, quiet or executor, lambda m: None,
                              f"local search {names[min(names)]}", record)
            found.update({name: float(score[name]) for name in names.values()})
            rounds.answer({j: float(score[name]) for j, name in names.items()})
    finally:
        rounds.close()
        for t in threads:
            t.join()
    _merge_stages(record, "local search")
    log(f"local search: {len(found)} designs from {', '.join(starts)}, best "
        f"{min(found.values(), default=float('nan')):.4g}")
    ranked = {**{a: screened[a] for a in alive if screened.get(a) is not None}, **found}
    return _best(ranked, len(ranked))


def _merge_stages(record: TuneRecord, label: str) -> None:
    """The stages ``<label> <name>`` of one evaluation each (a sequential search's) as one stage ``label``."""
    parts = [k for k in record.stages if k.startswith(f"{label} ")]
    if not parts:
        return
    merged = {"designs": [], "keys": {}, "score": {}, "failed": {}, "metric": {}, "groups": None, "group_score": {},
              "seconds": 0.0, "computed_chunks": {}}
    for k in parts:
        info = record.stages.pop(k)
        merged["designs"] += [n for n in info["designs"] if n not in merged["designs"]]
        for field in ("keys", "score", "failed", "metric", "group_score", "computed_chunks"):
            merged[field].update(info[field])
        merged["groups"], merged["seconds"] = info["groups"], merged["seconds"] + info["seconds"]
    merged["seconds"] = round(merged["seconds"], 3)
    record.stages[label] = merged


def _write_screen(search: Search, entries: dict[str, dict], record: TuneRecord, root: Path, confirm: Pool) -> None:
    """The ``screen`` group: the references and every design, their factors, their score at each stage (NaN where
    not evaluated there) and their metric groups' scores at the screen."""
    import xarray as xr

    references = search.references
    names = [r["name"] for r in references] + list(entries)
    values = np.full((len(names), len(search.labels)), np.nan)
    values[0] = search.values({"name": names[0], **search.nominal})  # the baseline: the nominal design
    for i, n in enumerate(names[len(references):], start=len(references)):
        values[i] = search.values(entries[n])
    stages = [s for s in record.stages if not s.startswith("local search")] + ["confirm"]
    score = np.full((len(names), len(stages)), np.nan)
    for name, info in record.stages.items():
        j = stages.index(name) if name in stages else 0  # a local search's designs: at the screen's fidelity
        for n, v in info["score"].items():
            if n in names and v is not None and (name in stages or n != references[0]["name"]):
                score[names.index(n), j] = v
    key = np.full((len(names), len(stages)), "", dtype=object)
    for name, info in record.stages.items():
        j = stages.index(name) if name in stages else 0
        for n, k in info["keys"].items():
            if n in names and (name in stages or n != references[0]["name"]):
                key[names.index(n), j] = k
    for n, info in record.confirm.designs.items():
        key[names.index(n), -1] = info["key"]
    ranking = xr.open_zarr(root, group="ranking", consolidated=False)
    metrics = [str(m) for m in ranking["metric"].values]
    for n, v in zip((str(c) for c in ranking["controller"].values), ranking["score"].values):
        if n in names:
            score[names.index(n), -1] = v
    screen = record.stages[stages[0]]
    groups = screen["groups"]
    group_score = np.full((len(names), len(groups)), np.nan)
    metric = np.full((len(names), len(metrics)), np.nan)
    for name, info in record.stages.items():
        if name == stages[0] or name.startswith("local search"):
            for n in info["designs"]:
                if n in names and not (name != stages[0] and n == references[0]["name"]):
                    group_score[names.index(n)] = [np.nan if v is None else v for v in info["group_score"][n]]
                    metric[names.index(n)] = [np.nan if v is None else v for v in info["metric"][n]]
    ds = xr.Dataset(
        {"design_value": (("design", "variable"), values,
                           {"units": "as each design variable's", "long_name": "the value of each searched design "
                            "variable (in the space; the baseline's nominal; NaN: not a point of it)"}),
         "score": (("design", "stage"), score, {"units": "1", "long_name": "score at each stage (lower: more robust; "
                                                "normalised by the baseline design's at the same fidelity)"}),
         "group_score": (("design", "metric_group"), group_score, {"units": "1", "long_name": "each metric group's "
                                                                   "score at the screen"}),
         "oa_metric": (("design", "metric"), metric, {"units": "as the metric", "long_name": "each metric at the "
                                                   "screen (worst-case deviation from the design's reference)"}),
         "design_key": (("design", "stage"), key, {"long_name": "the design's store at each stage: "
                                                   "designs/<key> ('': not evaluated there)"}),
         "finalist": (("design",), np.array([n in record.finalists for n in names], dtype="i1"),
                      {"units": "1", "long_name": "1: confirmed with the full analysis as a finalist"})},
        coords={"design": ("design", np.array(names, dtype=object), {"long_name": "design: the references, then "
                                                                     "the screened ones"}),
                "variable": ("variable", np.array(search.labels, dtype=object),
                             {"long_name": "searched entry of a design variable (name[entry] for one of several)"}),
                "stage": ("stage", np.array(stages, dtype=object), {"long_name": "evaluation stage (fidelity)"}),
                "metric_group": ("metric_group", np.array(groups, dtype=object), {"long_name": "group of metrics"}),
                "metric": ("metric", np.array(metrics, dtype=object), {"long_name": "ranking metric"})})
    write_group(root, "screen", ds, {"record": json.dumps({k: {kk: vv for kk, vv in v.items()  # the arrays hold the rest
                                                               if kk in ("designs", "seconds", "failed",
                                                                         "computed_chunks")}
                                                           for k, v in record.stages.items()}),
                                     "finalists": json.dumps(record.finalists),
                                     "confirm": json.dumps({
                                         "designs": list(confirm.names), "timings": record.confirm.timings,
                                         "computed_chunks": sum(sum(d.get("computed_chunks", {}).values())
                                                                for d in record.confirm.designs.values()),
                                         "failed": [n for n, d in record.confirm.designs.items()
                                                    if d["status"] != "analysed"]}),
                                     "search": json.dumps({"designs": search.designs, "seed": search.seed,
                                                           "screen": search.screen, "rungs": list(search.rungs),
                                                           "keep": search.keep, "finalists": search.finalists,
                                                           "local": search.local, "local_starts": search.local_starts,
                                                           "space": {d.label: [d.low, d.high, d.scale]
                                                                     for d in search.dimensions}}),
                                     "references": json.dumps(list(references))})

