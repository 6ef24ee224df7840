"""``sts-reach compare``: a pool of controller designs (:mod:`workflow.design.pool`) analysed as one batch
into one store, and ranked by their worst case.

The store: ``designs/<key>/`` holds each design's whole analysis (a run store of its own, bound to
its configuration; ``key`` is its hash, so adding or changing a design computes that design only and
leaves the others' groups untouched). The root groups, rewritten from those after every run:
``bounds`` (the final bounds of every design along a ``controller`` dimension), ``hull`` (the
Monte Carlo hull of each design's sampled trajectories) and ``ranking`` (metrics, scores, ranks).

How it runs: the integrations of every design go to the cluster as one batch, interleaved design by
design; then the phases after the integrations (bounds, convergence, refinement) run for several
designs at once (``compare.parallel_designs``), each submitting its own tasks to the same cluster.
A design that cannot be analysed is marked failed with its reason, and the others go on.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import zip_longest
from pathlib import Path
from typing import Any, Callable

import numpy as np
import xarray as xr
import zarr

from sts_core import ranking
from sts_core.description import SYMBOLS
from storage.lock import RunLock
from storage.schema import SCHEMA_VERSION
from storage.store import Store, StoreError, make_dataset, store_attrs, write_group

from ..run.pipeline import RunRecord, derived_groups, integration_tasks, package_version
from .pool import Design, Pool
from ..run.tasks import run_chunk, trajectory_hull

KIND = "sts-reach comparison"
ROOT_GROUPS = ("bounds", "hull", "ranking")  # "bounds": the schema's "comparison" variables


@dataclass
class ComparisonRecord:
    """What a comparison did: wall time per phase, and per design its key, status and work."""

    timings: dict[str, float] = field(default_factory=dict)
    designs: dict[str, dict[str, Any]] = field(default_factory=dict)
    finals: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)  # analyse_each_design's

    def phase(self, name: str, start: float) -> None:
        self.timings[name] = round(time.perf_counter() - start, 3)


def open_comparison(path: str | Path, kind: str = KIND) -> Path:
    """The comparison store at ``path`` (created when absent; ``kind``: a comparison's or a search's); a run
    store or anything else is refused."""
    path = Path(path)
    what = "comparison" if kind == KIND else "search"
    if not path.exists():  # made under a temporary name and renamed: two commands starting at once make one
        tmp = path.with_name(f"{path.name}.partial-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        root = zarr.open_group(tmp, mode="w-", zarr_format=3)
        root.attrs.update({"kind": kind, "schema_version": SCHEMA_VERSION, "sts_reach_version": package_version(),
                           "title": "sts-reach: controller designs compared by their reachable sets"})
        zarr.open_group(tmp / "designs", mode="w-", zarr_format=3)
        try:
            tmp.rename(path)
        except OSError:  # another command made it first: its store is checked below as any existing one
            shutil.rmtree(tmp, ignore_errors=True)
    if path.exists():
        if not (path / "zarr.json").is_file():
            raise StoreError(f"{path}: exists and is not an sts-reach {what} store (no zarr.json); use another --store")
        attrs = store_attrs(path)
        if attrs.get("kind") != kind:
            raise StoreError(f"{path}: exists and is not a {what} store (a run store, or another kind? use another "
                             "--store)")
        if attrs.get("schema_version") != SCHEMA_VERSION:
            raise StoreError(f"{path}: written with store schema version {attrs.get('schema_version')}, and this "
                             f"sts-reach reads and writes version {SCHEMA_VERSION}; it is left untouched.")
    return path


def design_store(root: Path, design: Design) -> Store:
    return Store.open_or_create(root / "designs" / design.key, design.config.identity, design.config.hash,
                                package_version())


def run_comparison(pool: Pool, path: str | Path, executor, log: Callable[[str], None] = print,
                   quiet_executor=None) -> ComparisonRecord:
    """Analyse every design of ``pool`` into the comparison store at ``path`` (resuming whatever is
    there) and write the root groups. ``quiet_executor``: the same cluster without progress output,
    for the phases that run for several designs at once."""
    record = ComparisonRecord()
    root = open_comparison(path)
    with RunLock(root):
        stores = analyse_designs(pool, root, executor, record, log, quiet_executor)
        write_comparison(pool, root, stores, record, executor)
    return record


def write_comparison(pool: Pool, root: Path, stores: dict[str, Store], record: ComparisonRecord, executor) -> None:
    """The Monte Carlo hulls of the analysed designs (tasks), then the root groups ``bounds``, ``hull`` and
    ``ranking`` (:func:`write_root_groups`)."""
    start = time.perf_counter()
    ok = [n for n in stores if record.designs[n]["status"] == "analysed"]
    hulls = executor.map(trajectory_hull, [(str(stores[n].path), pool.design(n).config.to_json()) for n in ok],
                         label="Monte Carlo hulls")
    record.phase("Monte Carlo hulls", start)
    start = time.perf_counter()
    write_root_groups(pool, root, stores, record, dict(zip(ok, hulls)))
    record.phase("ranking", start)


def analyse_design(store_path: str, config_json: str, threads: int | None = 1) -> dict:
    """One design's whole analysis in this process, as ``sts-reach run --serial`` makes it (resuming its store):
    its problem, its integrations, its derived groups; a search's designs are each one such task, so that
    the client does nothing per design. Returns its status ("analysed" or "failed"), the reason, the chunks
    computed per group and the seconds; never raises for the design's own failure."""
    from ..config import sample_groups
    from ..run.executors import SerialExecutor
    from ..run.pipeline import final_bounds, integration_failures
    from ..run.tasks import limit_threads, load_config, run_chunk

    limit_threads(threads)
    start = time.perf_counter()
    out = {"status": "failed", "reason": "", "computed_chunks": {}, "pid": os.getpid()}
    try:  # its problem: for STS the Riccati solve, which a design's weights can make fail
        config = load_config(config_json)
    except Exception as exc:  # a failed design is data: no store is made for it
        return {**out, "reason": f"{type(exc).__name__}: {exc}", "seconds": round(time.perf_counter() - start, 3)}
    store = Store.open_or_create(store_path, config.identity, config.hash, package_version())
    record = RunRecord()
    with RunLock(store.path):
        for task in integration_tasks(config, store, record, lambda m: None):
            record.task_summaries.append(run_chunk(*task, threads=threads))
        out["computed_chunks"] = {g: len(c) for g, c in record.computed_chunks.items()}
        reason = integration_failures(store, sample_groups(config))
        if reason:
            out["reason"] = reason
        else:
            try:
                serial = SerialExecutor()
                serial.threads, serial.show_progress = threads, False
                derived_groups(config, store, serial, record, lambda m: None)
                out.update(status="analysed", final=final_bounds(store))  # the client reads no store
            except Exception as exc:
                out["reason"] = f"{type(exc).__name__}: {exc}"
    # no later task of this process asks this design's configuration again (a search's next stage is another
    # fidelity): the cache would hold 64 of them, 25-35 MB each for STS (its closed loop's schedule table)
    load_config.cache_clear()
    return {**out, "timings": dict(record.timings), "seconds": round(time.perf_counter() - start, 3)}


def analyse_designs(pool: Pool, root: Path, executor, record: ComparisonRecord, log: Callable[[str], None],
                    quiet_executor=None) -> dict[str, Store]:
    """Every design of ``pool`` analysed into ``root``/designs (resuming what is there): the integrations of
    all of them as one batch, interleaved design by design, then their derived groups, several designs at
    once (``compare.parallel_designs``); each design's status, reason and work in ``record.designs``. The
    caller holds the root's lock."""
    from ..config import sample_groups
    from ..run.pipeline import integration_failures

    start = time.perf_counter()
    stores: dict[str, Store] = {}
    records: dict[str, RunRecord] = {}
    tasks: dict[str, list[tuple]] = {}
    for d in pool.designs:
        record.designs[d.name] = {"key": d.key, "status": "failed" if d.error else "analysed", "reason": d.error or ""}
        if d.error:
            log(f"design {d.name!r}: FAILED before any work: {d.error}")
            continue
        stores[d.name] = design_store(root, d)
        records[d.name] = RunRecord()
        tasks[d.name] = list(integration_tasks(d.config, stores[d.name], records[d.name], lambda m, n=d.name: None))
    todo = sum(len(v) for v in tasks.values())
    log(f"integrations: {todo} chunks to compute for {sum(1 for v in tasks.values() if v)} of "
        f"{len(tasks)} designs")
    record.phase("reference", start)

    start = time.perf_counter()
    interleaved = [t for group in zip_longest(*tasks.values()) for t in group if t is not None]
    summaries = executor.map(run_chunk, interleaved, label="integrations")
    by_store = {str(s.path): n for n, s in stores.items()}
    for t, s in zip(interleaved, summaries):
        records[by_store[t[0]]].task_summaries.append(s)
    record.phase("integrations", start)

    for name, store in stores.items():
        reason = integration_failures(store, sample_groups(pool.design(name).config))
        if reason:
            record.designs[name].update(status="failed", reason=reason)
            log(f"design {name!r}: FAILED: {reason}")

    start = time.perf_counter()
    lock = threading.Lock()

    def derive(name: str) -> None:
        d, store, rec = pool.design(name), stores[name], records[name]
        t0 = time.perf_counter()
        try:
            with RunLock(store.path):
                derived_groups(d.config, store, quiet_executor or executor, rec,
                               lambda m: log(f"design {name!r}: {m}"))
        except Exception as exc:  # a failed design is data: its reason is kept, the others go on
            with lock:
                record.designs[name].update(status="failed", reason=f"{type(exc).__name__}: {exc}")
            log(f"design {name!r}: FAILED: {type(exc).__name__}: {exc}")
        with lock:
            record.designs[name].update(
                seconds=round(time.perf_counter() - t0, 3), timings=dict(rec.timings),
                computed_chunks={g: len(c) for g, c in rec.computed_chunks.items()},
                task_seconds=round(sum(s["seconds"] for s in rec.task_summaries), 3))

    ok = [n for n in stores if record.designs[n]["status"] == "analysed"]
    serial = getattr(executor, "client", None) is None
    with ThreadPoolExecutor(max_workers=1 if serial else pool.parallel_designs) as threads:
        list(threads.map(derive, ok))
    record.phase("bounds and refinement", start)
    return stores


def analyse_each_design(pool: Pool, root: Path, executor, record: ComparisonRecord,
                        log: Callable[[str], None]) -> dict[str, Store]:
    """Every design of ``pool`` analysed into ``root``/designs as one task per design
    (:func:`analyse_design`: its problem, integrations and derived groups on one worker),
    for many small designs (a search's screen): the client does nothing per design, the cluster's workers
    share the designs. The stores of the analysed designs; each design's status, reason and work in
    ``record.designs``. The caller holds the root's lock."""

    start = time.perf_counter()
    todo = [d for d in pool.designs if not d.error]
    for d in pool.designs:
        record.designs[d.name] = {"key": d.key, "status": "failed", "reason": d.error or ""}
    results = executor.map(analyse_design, [(str(root / "designs" / d.key), d.config.to_json()) for d in todo],
                           label="designs")
    stores = {}
    for d, r in zip(todo, results):
        record.designs[d.name].update(r)
        if "final" in r:
            record.finals[d.name] = record.designs[d.name].pop("final")
        if r["status"] == "analysed":
            stores[d.name] = design_store(root, d)
        else:
            log(f"design {d.name!r}: FAILED: {r['reason']}")
    record.phase("designs", start)
    return stores


def _stacked(ds: xr.Dataset, kind: str) -> dict[str, np.ndarray]:
    return {f"{sym}_{side}": ds[f"{sym}_{side}"].values for sym, _ in SYMBOLS for side in kind}


def design_bounds(pool: Pool, stores: dict[str, Store], record: ComparisonRecord) -> dict[str, np.ndarray]:
    """Every design's final bounds and reference, {"x_lower": (C, T, n_x), ..., "x_hat": ...} in the pool's
    order; NaN for a design that failed (its reference still, when it has one). A design's
    :func:`~workflow.run.pipeline.final_bounds` is read from the store unless ``record.finals`` has it (returned by
    the task that analysed it)."""
    from ..run.pipeline import final_bounds

    shared = pool.shared
    sizes, T = shared.description.sizes, len(shared.description.t_eval)
    dims = {"x": sizes["state"], "y": sizes["output"], "u": sizes["input"]}
    C = len(pool.names)
    out = {f"{sym}_{side}": np.full((C, T, n), np.nan) for sym, n in dims.items() for side in ("lower", "upper", "hat")}
    for c, name in enumerate(pool.names):
        store = stores.get(name)
        if store is None:
            continue
        analysed = record.designs[name]["status"] == "analysed"
        final = record.finals.get(name) or final_bounds(store, bounds=analysed)
        for k, v in final.items():
            if analysed or k.endswith("_hat"):
                out[k][c] = v
    return out


def write_root_groups(pool: Pool, root: Path, stores: dict[str, Store], record: ComparisonRecord,
                      hulls: dict[str, dict[str, np.ndarray]]) -> None:
    """``comparison``, ``hull`` and ``ranking`` from the designs' groups (replacing the previous ones)."""
    shared = pool.shared
    schema, t = shared.schema, shared.description.t_eval
    names = list(pool.names)
    C = len(names)
    bounds = design_bounds(pool, stores, record)
    hull = {k: np.full_like(bounds[k], np.nan) for k in bounds if not k.endswith("_hat")}
    confirmed = np.full(C, -1, dtype="i1")  # -1: not checked (no refinement), 0: not confirmed, 1: confirmed
    epsilon = np.full(C, np.nan)
    conv: dict[str, dict] = {}
    for c, name in enumerate(names):
        info = record.designs[name]
        store = stores.get(name)
        if store is None or info["status"] != "analysed":
            continue
        final = store.final_group()
        for k, v in hulls[name].items():
            hull[k][c] = v
        if final == "falsified":
            rec = json.loads(store.group_attrs("falsified")["record"])
            confirmed[c] = int(bool(rec["converged"]))
            if rec.get("holdout"):
                epsilon[c] = rec["holdout"]["any"]["epsilon"]
        else:
            h = store.group_attrs("bounds").get("holdout")
            if h:
                epsilon[c] = json.loads(h)["any"]["epsilon"]
        if store.has_group("convergence"):
            conv[name] = _stacked(store.open("convergence"), ("lower", "upper")) | {
                "n": store.open("convergence")["n_samples"].values}
    status = np.array([0 if record.designs[n]["status"] == "analysed" else 1 for n in names], dtype="i1")
    reason = np.array([record.designs[n]["reason"] for n in names], dtype=object)
    keys = np.array([record.designs[n]["key"] for n in names], dtype=object)
    controller = xr.DataArray(np.array(names, dtype=object), dims="controller",
                              attrs={"long_name": schema.coords["controller"][1]})

    def write(group: str, schema_group: str, data: dict, attrs: dict, **coords) -> None:
        write_group(root, group, make_dataset(schema, schema_group, data, t).assign_coords(controller=controller,
                                                                                          **coords), attrs)

    shutil.rmtree(root / "ranking", ignore_errors=True)  # written last: present only beside the bounds it ranks
    write("bounds", "comparison", {**bounds, "status": status, "reason": reason, "design_key": keys},
          {"pool": json.dumps(pool.describe()), "record": json.dumps(record.designs)})
    write("hull", "hull", hull, {})

    scores = rank_designs(pool, names, bounds, hull, conv)
    metric = xr.DataArray(np.array([m.name for m in pool.metrics], dtype=object), dims="metric",
                          attrs={"long_name": schema.coords["metric"][1]})
    groups = xr.DataArray(np.array(scores.pop("groups"), dtype=object), dims="metric_group",
                          attrs={"long_name": schema.coords["metric_group"][1]})
    n_samples = scores.pop("n_samples")
    spearman = scores.pop("spearman")
    normalise = scores.pop("normalise")
    answers, requirement = requirement_answers(names, stores, record, len(shared.description.parameters))
    write("ranking", "ranking", {**scores, "status": status, "reason": reason, "confirmed": confirmed,
                                 "epsilon": epsilon, **answers}, {"spearman": json.dumps(spearman),
                                                       "metrics": json.dumps([m.to_dict() for m in pool.metrics]),
                                                       "baseline": pool.baseline, "combine": pool.combine,
                                                       "normalise": normalise, "normalise_asked": pool.normalise},
          metric=metric, metric_group=groups, n_samples=np.asarray(n_samples, dtype=np.int64), requirement=requirement)


def requirement_answers(names: list[str], stores: dict[str, Store], record: ComparisonRecord, n_p: int
                        ) -> tuple[dict[str, np.ndarray], xr.DataArray]:
    """Each analysed design's verdicts, margins and counterexamples from its ``requirements`` group (every
    requirement any design answers, in order of appearance): the ranking's requirement variables, and their
    ``requirement`` coordinate."""
    answered: dict[str, xr.Dataset] = {}
    for name in names:
        store = stores.get(name)
        if store is not None and record.designs[name]["status"] == "analysed" and store.has_group("requirements"):
            answered[name] = store.open("requirements").load()
    reqs = list(dict.fromkeys(str(r) for ds in answered.values() for r in ds["requirement"].values))
    C, R = len(names), len(reqs)
    out = {"requirement_verdict": np.full((C, R), "", dtype=object),
           "requirement_margin_lower": np.full((C, R), np.nan), "requirement_margin_upper": np.full((C, R), np.nan),
           "counterexample_p": np.full((C, R, n_p), np.nan)}
    for c, name in enumerate(names):
        ds = answered.get(name)
        for r, req in enumerate(reqs):
            if ds is None or req not in ds["requirement"].values:
                continue
            one = ds.sel(requirement=req)
            out["requirement_verdict"][c, r] = str(one["verdict"].values)
            out["requirement_margin_lower"][c, r] = float(one["margin_lower"])
            out["requirement_margin_upper"][c, r] = float(one["margin_upper"])
            out["counterexample_p"][c, r] = one["counterexample_p"].values
    return out, xr.DataArray(np.array(reqs, dtype=object), dims="requirement",
                             attrs={"long_name": "requirement answered by the designs (its name)"})


def metric_values(pool: Pool, description, bounds: dict[str, np.ndarray], reference: dict[str, np.ndarray]
                  ) -> np.ndarray:
    """(C, M): every metric of the pool from bounds {"x_lower": (C, T, n_x), ...} about the references: a
    worst-case deviation, or a requirement's shortfall −ρ̲ (:class:`~workflow.design.pool.Metric`)."""
    from sts_core.requirements import bounds_margin

    comp = description.components
    requirements = {r.name: r for r in pool.shared.requirements}
    stack = lambda fmt: np.concatenate([bounds[fmt.format(s)] if fmt.format(s) in bounds else reference[fmt.format(s)]  # noqa: E731
                                        for s, _ in SYMBOLS], axis=-1)
    out = []
    for m in pool.metrics:
        if m.requirement:
            lower, upper, ref = stack("{}_lower"), stack("{}_upper"), stack("{}_hat")
            req = requirements[m.requirement]
            out.append(np.array([-bounds_margin(req, lower[c], upper[c], ref[c], description.t_eval)[0]
                                 if np.all(np.isfinite(lower[c][:, req.index])) else np.nan for c in range(len(lower))]))
            continue
        idx = [comp[m.variable].names.index(c) for c in m.components]
        out.append(ranking.worst_case_deviation(bounds[f"{m.variable}_lower"][..., idx],
                                                bounds[f"{m.variable}_upper"][..., idx],
                                                reference[f"{m.variable}_hat"][..., idx], at=m.at, reduce=m.reduce))
    return np.stack(out, axis=1)


def normaliser_used(pool: Pool, names: list[str], values: np.ndarray) -> str:
    """``compare.normalise``, or "best" when the baseline design has no metrics (it failed)."""
    if pool.normalise == "baseline" and not np.all(np.isfinite(values[names.index(pool.baseline)])):
        return "best"
    return pool.normalise


def _normaliser(pool: Pool, names: list[str], values: np.ndarray) -> np.ndarray:
    """What each metric is divided by: the baseline's (or the best design's) value; for a requirement's
    shortfall, which may be negative, its magnitude (1 where it is 0), so that lower stays more robust."""
    how = normaliser_used(pool, names, values)
    if how == "none":
        return np.ones(values.shape[1])
    by = np.fmin.reduce(values, axis=0) if how == "best" else values[names.index(pool.baseline)]
    margin = np.array([bool(m.requirement) for m in pool.metrics])
    return np.where(margin, np.where(np.abs(by) > 0, np.abs(by), 1.0), by)


def scores(pool: Pool, names: list[str], bounds: dict) -> dict[str, Any]:
    """The metrics of each design from its bounds about its reference, normalised (``compare.normalise``),
    the combined score (lower: more robust) and each metric group's score (C, G)."""
    description = pool.shared.description
    ref = {f"{s}_hat": bounds[f"{s}_hat"] for s, _ in SYMBOLS}
    w = np.array([m.weight for m in pool.metrics])
    used = w > 0  # a metric of weight 0 is reported, never combined (not even its NaN)
    metric = metric_values(pool, description, bounds, ref)
    normalised = ranking.normalised(metric, _normaliser(pool, names, metric))
    groups = list(dict.fromkeys(m.group for m in pool.metrics))

    def group_of(g: str) -> np.ndarray:
        cols = np.array([m.group == g for m in pool.metrics]) & used
        return (ranking.combined_score(normalised[:, cols], w[cols], pool.combine) if cols.any()
                else np.full(len(names), np.nan))

    return {"metric": metric, "normalised": normalised, "groups": groups,
            "score": ranking.combined_score(normalised[:, used], w[used], pool.combine),
            "group_score": np.stack([group_of(g) for g in groups], axis=1)}


def rank_designs(pool: Pool, names: list[str], bounds: dict, hull: dict, conv: dict) -> dict[str, Any]:
    """Metrics, normalised metrics, scores and ranks by the over-approximation and by the Monte Carlo
    hull, group scores, the Pareto front, and the ranking's convergence in the sample count."""
    ref = {f"{s}_hat": bounds[f"{s}_hat"] for s, _ in SYMBOLS}
    by_bounds, by_hull = scores(pool, names, bounds), scores(pool, names, {**hull, **ref})
    oa, oa_n, score = by_bounds["metric"], by_bounds["normalised"], by_bounds["score"]
    mc, mc_n, mc_score = by_hull["metric"], by_hull["normalised"], by_hull["score"]
    groups, group_score = by_bounds["groups"], by_bounds["group_score"]
    if len(groups) >= 2:
        pareto = ranking.pareto_front(group_score[:, :2])
    else:  # one objective: the front is its best design(s)
        pareto = np.isfinite(score) & (score == np.fmin.reduce(score))
    rho, p, n = ranking.rank_correlation(score, mc_score)
    # the ranking from the first N samples of P_b (sampled over-approximation, before the refinement)
    edges = sorted({int(e) for c in conv.values() for e in c["n"]})
    ok = [k for k, nm in enumerate(names) if nm in conv]
    common = [e for e in edges if all(e in conv[names[k]]["n"] for k in ok)]
    score_at_n = np.full((len(common), len(names)), np.nan)
    for i, e in enumerate(common):
        b = {key: np.full_like(bounds[key], np.nan) for key in bounds}
        for k in ok:
            j = list(conv[names[k]]["n"]).index(e)
            for key in conv[names[k]]:
                if key != "n":
                    b[key][k] = conv[names[k]][key][j]
        score_at_n[i] = scores(pool, names, {**b, **ref})["score"]
    rho_n = np.array([ranking.rank_correlation(score_at_n[i], score_at_n[-1])[0] for i in range(len(common))])
    return {"oa_metric": oa, "mc_metric": mc, "oa_normalised": oa_n, "mc_normalised": mc_n, "score": score,
            "mc_score": mc_score, "rank": ranking.ranks(score), "mc_rank": ranking.ranks(mc_score),
            "group_score": group_score, "pareto": pareto.astype("i1"), "groups": groups,
            "score_at_n": score_at_n, "rank_correlation_at_n": rho_n, "n_samples": common,
            "spearman": {"rho": rho, "p_value": p, "n": n}, "normalise": normaliser_used(pool, names, oa)}
