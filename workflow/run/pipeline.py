"""The whole analysis as a plan of tasks over chunks:

sample chunks (integration with sensitivities) and validation chunks → the store → lazy sampled
bounds (xarray on the dask-backed store) → distinct vertices → vertex simulations → Proposition 1
for x, y and u → falsification starts → widened bounds → containment → the ``bounds`` and
``falsified`` groups → the chunks' sums → the ``sensitivity`` group (:mod:`workflow.run.importance`).
Re-running recomputes only what the store lacks; results are identical.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from sts_core import latin_hypercube, uniform_samples
from sts_core.bounds import combine_bounds, sampled_bounds
from sts_core.description import SYMBOLS
from sts_core.overapprox import OverApproximation, over_approximate
from sts_core.refinement import Found, holdout_bound, refine
from sts_core.validation import Witnesses
from storage.lock import RunLock
from storage.store import Store, make_dataset, tidy_leftovers

from ..config import DERIVED_GROUPS, RunConfig, derived_groups_wanted, package_version, sample_groups
from .tasks import (check_chunk, falsification_start, keep_in_process, packed_config, run_chunk,
                    segment_sensitivity_bounds, simulate_vertices, systems, warm_up_run)

VERTEX_CHUNK = 256
BOUNDS_WINDOW = 64  # sample chunks of stored bounds read at a time


@dataclass
class RunRecord:
    """What a run did: wall time per phase, tasks computed, failures, vertex counts."""

    timings: dict[str, float] = field(default_factory=dict)
    computed_chunks: dict[str, list[int]] = field(default_factory=dict)
    failed_samples: int = 0
    repaired_chunks: dict[str, list[int]] = field(default_factory=dict)  # damaged chunks found and recomputed
    removed_groups: dict[str, list[str]] = field(default_factory=dict)  # damaged groups removed and recomputed
    vertices: dict[str, int] = field(default_factory=dict)
    falsification: dict | None = None
    task_summaries: list[dict] = field(default_factory=list, repr=False)

    def phase(self, name: str, start: float) -> dict[str, str]:
        """Record the seconds of the stage ``name`` since ``start``; they are returned as the attribute of the
        group the stage writes (``timings``), from which the report's table of every stage is read."""
        self.timings[name] = round(time.perf_counter() - start, 3)
        return {"timings": json.dumps({name: self.timings[name]})}


def open_store(config: RunConfig, store_path: str | Path) -> Store:
    return Store.open_or_create(store_path, config.identity, config.hash, package_version())


def prepare_store(config: RunConfig, store: Store) -> Iterator[str]:
    """The reference group, then the template of each sample group, each group's name yielded as soon as
    its template exists: the simulation groups first, P_b last (its Latin hypercube imports scipy.stats)."""
    d, schema = config.description, config.schema
    t = d.t_eval
    s = config["sampling"]
    if not store.has_group("reference"):
        extra = {k: values for k, (_, values, _, _) in d.extra_reference.items()}
        store.write_group("reference", make_dataset(schema, "reference", {
            **{k: d.reference[k] for k in ("x_hat", "u_hat", "y_hat")}, **extra,
            "p_hat": d.box.nominal, "p_lower": d.box.lower, "p_upper": d.box.upper}, t),
            attrs={"problem": json.dumps(d.describe())})
    T, n = len(t), d.sizes
    sim = {"x": (T, n["state"]), "y": (T, n["output"]), "u": (T, n["input"])}
    if s["validation_samples"]:
        store.init_sample_group(schema, "validation",
                                uniform_samples(d.box, s["validation_samples"], s["validation_seed"]),
                                t, s["simulation_chunk_size"], sim)
        yield "validation"
    if s["corners"]:
        store.init_sample_group(schema, "corners", d.box.corners(), t, s["simulation_chunk_size"], sim)
        yield "corners"
    per_chunk = {name: tuple(schema.sizes[dim] for dim in dims[1:])
                 for name, (dims, _, _) in schema.variables["samples"].items() if dims[0] == "chunk"}
    store.init_sample_group(schema, "samples", latin_hypercube(d.box, s["samples"], s["seed"]), t, s["chunk_size"],
                            {"x": (T, n["state"]), "S_x": (T, n["state"], n["param"]), **per_chunk})
    yield "samples"


def final_bounds(store: Store, bounds: bool = True) -> dict[str, np.ndarray]:
    """The store's reference {"x_hat": (T, n_x), ...} and, with ``bounds``, its final bounds ("x_lower", ...:
    the refined ones when the refinement ran, else the sampled over-approximation)."""
    from storage.store import open_group

    out = {}
    ref = open_group(store.path, "reference")
    for sym, _ in SYMBOLS:
        out[f"{sym}_hat"] = ref[f"{sym}_hat"].values
    if bounds:
        final = open_group(store.path, store.final_group())
        for sym, _ in SYMBOLS:
            for side in ("lower", "upper"):
                out[f"{sym}_{side}"] = final[f"{sym}_{side}"].values
    return out


def integration_failures(store: Store, groups: list[str]) -> str:
    """Why a design cannot be ranked when some of its stored trajectories failed to integrate ("" when none
    did): a comparison's bounds must hold for every sample of the box."""
    counts = {}
    for g in groups:
        status = store.read_region(g, "status", slice(None))
        counts[g] = (int(np.sum(status > 0)), int(status.size))
    n_failed = sum(f for f, _ in counts.values())
    if not n_failed:
        return ""
    return (f"{n_failed} of {sum(n for _, n in counts.values())} trajectories failed to integrate ("
            + ", ".join(f"{g}: {f}" for g, (f, _) in counts.items() if f)
            + "): the closed loop diverges or stiffens for some parameters of the box")


def pending_chunks(store: Store, groups: list[str], verify: bool = False,
                   repaired: dict[str, list[int]] | None = None) -> dict[str, list[int]]:
    """Chunks to compute: no completion record, or marked complete but damaged on disk (``verify``: also
    those whose data does not read back, a checksum failing); the damaged ones go into ``repaired``."""
    out = {}
    for group in groups:
        _, out[group], damaged = store.chunk_state(group, verify=verify)
        if damaged:
            store.invalidate_chunks(group, damaged)
            store.note_repair(group, damaged, "verified" if verify else "size")
            if repaired is not None:
                repaired[group] = damaged
    return out


def remove_damaged_groups(config: RunConfig, store: Store, verify: bool, log) -> dict[str, list[str]]:
    """Every group of the store whose metadata (or, with ``verify``, a derived group's data) cannot be read,
    removed so that this run computes it again from what it depends on: group → what was wrong. A sample
    group removed is computed again whole, and so is everything derived from it."""
    removed = {}
    for group in ("reference", *sample_groups(config), *DERIVED_GROUPS):
        if not (store.path / group).exists():
            continue
        bad = store.group_damage(group, verify=verify and group in DERIVED_GROUPS)
        if bad:
            store.remove_group(group)
            removed[group] = bad
            log(f"{group}: damaged ({'; '.join(bad[:3])}); removed, computed again")
    return removed


def lazy_sensitivities(config: RunConfig, store: Store, samples: slice = slice(None)
                       ) -> tuple[xr.DataArray, xr.DataArray, xr.DataArray]:
    """S^x, S^y (`eq:sensitivity y`) and S^u (`eq:sensitivity u reduced`) of the successful samples
    among ``samples``, lazily over the store's chunks (the graph covers those chunks only)."""
    d = config.description
    ds = store.open("samples").isel(sample=samples)
    ok = ds["status"] == 0
    S_x = ds["S_x"].where(ok)

    def mapped(fn, dim: str, names: tuple[str, ...]) -> xr.DataArray:
        return xr.apply_ufunc(
            fn, ds["x"], S_x, ds["p"], input_core_dims=[["time", "state"], ["time", "state", "param"], ["param"]],
            output_core_dims=[["time", dim, "param"]], dask="parallelized", output_dtypes=[float],
            dask_gufunc_kwargs={"output_sizes": {dim: len(names)}}).assign_coords({dim: list(names)})

    return S_x, mapped(d.output_sensitivity, "output", d.outputs.names), mapped(d.input_sensitivity, "input", d.inputs.names)


def sample_count_edges(n: int) -> list[int]:
    """The nested sample counts of the convergence study: 50, 100, 200, 500, 1000, … below n, then n."""
    steps = [k * 10**e for e in range(1, 8) for k in (1, 2, 5)]
    return [m for m in steps if 50 <= m < n] + [n]


def sampled_sensitivity_bounds(config: RunConfig, store: Store, executor, edges: list[int] | None = None
                               ) -> tuple[list[dict], int]:
    """Sampled bounds of S^x, S^y and S^u (`eq:SamplingApproach`) over the first N samples of P_b for
    every N in ``edges`` (default: all of them). The whole chunks of each nested set combine the bounds
    their integration tasks stored (:func:`~workflow.run.tasks.chunk_summaries`), BOUNDS_WINDOW chunks at a
    time, so memory does not grow with the number of samples; a part of a chunk (an N that is not a
    multiple of the chunk size) is reduced from its stored sensitivities on the cluster. Min and max
    are exact: any grouping gives the same bits."""
    store.require_complete("samples")
    status = store.read_region("samples", "status", slice(None))
    edges = edges or [len(status)]
    size = int(store.group_attrs("samples")["chunk_size"])
    parts: list[tuple[int, dict]] = []  # (end of the samples it covers, {sym: (lower, upper)})
    pieces: list[tuple[int, int]] = []  # parts of a chunk, reduced from S_x
    begin = 0
    for end in edges:
        first = -(-begin // size)  # the whole chunks within [begin, end) (the group's last one may be short)
        last = -(-end // size) if end == len(status) else end // size
        if first >= last:
            pieces.append((begin, end))
        else:
            pieces += [w for w in ((begin, first * size), (last * size, end)) if w[0] < w[1]]
            for c in range(first, last, BOUNDS_WINDOW):
                rows = slice(c, min(c + BOUNDS_WINDOW, last))
                parts.append((min(rows.stop * size, end), {sym: combine_bounds(
                    zip(*(store.read_region("samples", f"S_{sym}_chunk_{side}", rows) for side in ("lower", "upper"))),
                    check=False) for sym, _ in SYMBOLS}))
        begin = end
    if pieces:  # one graph for all of them (each compute costs ~0.3 s of scheduling)
        lazies = [lazy_sensitivities(config, store, slice(*w)) for w in pieces]
        flat = executor.compute(*[b for lazy in lazies for S in lazy for b in sampled_bounds(S, "sample", check=False)])
        n_b = 2 * len(SYMBOLS)
        parts += [(w[1], {sym: (flat[n_b * j + 2 * k], flat[n_b * j + 2 * k + 1]) for k, (sym, _) in enumerate(SYMBOLS)})
                  for j, w in enumerate(pieces)]
    n_failed = int(np.sum(status != 0))
    out = []
    for end in edges:
        use = [b for e, b in parts if e <= end]
        last = end == edges[-1]
        out.append({sym: combine_bounds((b[sym] for b in use), check=last) for sym, _ in SYMBOLS})
    return out, n_failed


def stack_bounds(bounds: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """[S^x; S^y; S^u] bounds stacked along the output axis: (T, n_x + n_y + n_u, n_p)."""
    lower = np.concatenate([bounds[s][0] for s, _ in SYMBOLS], axis=1)
    upper = np.concatenate([bounds[s][1] for s, _ in SYMBOLS], axis=1)
    return lower, upper


def unstack_bounds(config: RunConfig, lower: np.ndarray, upper: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {sym: (lower[:, sl], upper[:, sl]) for sym, _, sl in systems(config)}


def corner_indices(config: RunConfig, vertices: np.ndarray) -> np.ndarray:
    """Row of each vertex (m, n_p) of the box in the ``corners`` group (bit j set: p_j at its upper end)."""
    box = config.description.box
    bits = np.isclose(vertices, box.upper, rtol=0, atol=0) & (box.upper != box.lower)
    if not np.all(bits | (vertices == box.lower)):
        raise ValueError("vertex_evaluator: a vertex of Proposition 1 is not a corner of the box")
    return (bits.astype(np.int64) << np.arange(vertices.shape[1])).sum(axis=1)


def vertex_evaluator(config: RunConfig, store: Store, executor, record: RunRecord):
    """evaluate(vertices) → [x, ζ(x,π), K(t,x,π)] (m, T, n_x + n_y + n_u) at Proposition 1's vertices.

    Every vertex is a corner of the box: with the corners group in the store, its values are read
    from there (the very trajectories the corner check uses, identical whatever the run's history);
    otherwise the vertices are simulated as tasks, in an order fixed by the vertex set alone."""
    use_corners = store.has_group("corners") and not store.missing_chunks("corners")
    cache: dict[int, np.ndarray] = {}  # corner row → its stored values (the same bytes whenever read)
    simulated: dict[bytes, np.ndarray] = {}  # a vertex simulated (no corners group) → its values

    def evaluate(vertices: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        if use_corners:
            rows = corner_indices(config, vertices)
            new = np.setdiff1d(rows, np.fromiter(cache, dtype=np.int64, count=len(cache)))
            if len(new):
                got = np.concatenate([store.read_rows("corners", name, new) for name in ("x", "y", "u")], axis=2)
                got[store.read_rows("corners", "status", new) != 0] = np.nan
                cache.update(zip(new.tolist(), got))
            values = np.stack([cache[r] for r in rows.tolist()])
        else:  # simulated once each, in an order fixed by the new vertices alone
            new = [v for v in np.unique(vertices, axis=0) if v.tobytes() not in simulated]
            if new:
                new = np.array(new)
                pieces = [(config.to_json(), new[k:k + VERTEX_CHUNK]) for k in range(0, len(new), VERTEX_CHUNK)]
                x = np.concatenate(executor.map(simulate_vertices, pieces, label="vertex simulations"))
                simulated.update(zip((v.tobytes() for v in new), config.description.values(x, new)))
            values = np.stack([simulated[v.tobytes()] for v in vertices])
        record.timings["vertex values"] = round(record.timings.get("vertex values", 0.0) + time.perf_counter() - start, 3)
        return values

    return evaluate


def bounds_dataset(config: RunConfig, bounds: dict, lower: np.ndarray, upper: np.ndarray, d: np.ndarray,
                   group: str = "bounds", extra: dict | None = None) -> xr.Dataset:
    data = {}
    for sym, _, sl in systems(config):
        data[f"S_{sym}_lower"], data[f"S_{sym}_upper"] = bounds[sym]
        data[f"{sym}_lower"], data[f"{sym}_upper"] = lower[:, sl], upper[:, sl]
        data[f"{sym}_tight"] = np.all(d[:, sl] == 0, axis=(1, 2)).astype("i1")
    return make_dataset(config.schema, group, {**data, **(extra or {})}, config.description.t_eval)


def run_analysis(config: RunConfig, store_path: str | Path, executor, log=print, verify: bool = False) -> RunRecord:
    """The analysis of ``config`` into ``store_path``; resumes whatever is already there, and recomputes what
    is damaged (``verify``: also every chunk whose data does not read back, and every derived group that does
    not). One run at a time per store (a lock that a dead run does not leave behind)."""
    store = open_store(config, store_path)
    with RunLock(store.path):
        tidy_leftovers(store.path)
        return _run_analysis(config, store, executor, log, verify)


def integration_tasks(config: RunConfig, store: Store, record: RunRecord, log, verify: bool = False
                      ) -> Iterator[tuple]:
    """The sample-chunk tasks (:func:`~workflow.run.tasks.run_chunk`) that the store lacks, each group's as soon
    as its template exists (:func:`prepare_store`): an executor that submits as it iterates starts the
    simulation groups' tasks while P_b's template is made (~1 s of the client's, before any task ran)."""
    start = time.perf_counter()
    config.description  # the system's reference (for STS: its table and the Riccati solve), timed here
    pending: dict[str, list[int]] = {}
    # The simulation chunks (512 samples, ~1.5 s each on the STS system) before the sensitivity chunks (50, ~0.6 s):
    # the short tasks last, so that the workers finish together (measured: ~0.7 s of one idle worker at the end).
    record.removed_groups = remove_damaged_groups(config, store, verify, log)
    for group in prepare_store(config, store):
        pending.update(pending_chunks(store, [group], verify, record.repaired_chunks))
        if group == "samples":  # the last one: every count is known
            record.phase("reference", start)
            groups = sample_groups(config)
            record.computed_chunks = {g: pending[g] for g in groups}
            n_total = sum(store.group_attrs(g)["n_chunks"] for g in groups)
            log(f"integrations: {sum(len(v) for v in pending.values())} of {n_total} chunks to compute "
                + ", ".join(f"{g}: {len(pending[g])}" for g in groups))
        yield from ((str(store.path), config.to_json(), group, c) for c in pending[group])


def _run_analysis(config: RunConfig, store: Store, executor, log, verify: bool = False) -> RunRecord:
    record = RunRecord()
    keep_in_process(config)
    executor.warm_up(warm_up_run, config.to_json(), packed_config(config), share=True)
    start = time.perf_counter()  # the integrations' phase includes P_b's template, made while they start
    record.task_summaries = executor.map(run_chunk, integration_tasks(config, store, record, log, verify),
                                         label="integrations")
    record.phase("integrations", start)
    return derived_groups(config, store, executor, record, log)


def derived_groups(config: RunConfig, store: Store, executor, record: RunRecord, log) -> RunRecord:
    """Every group after the integrations (bounds, convergence, falsified, sensitivity, guaranteed) that the store
    lacks, or all of them when a chunk was (re)computed: they depend on every chunk."""
    pr = config.description
    derived = derived_groups_wanted(config)
    wants = {g: g in derived for g in DERIVED_GROUPS}
    recompute = any(record.computed_chunks.values())
    if recompute:  # every derived group goes first, so that a run killed meanwhile leaves none of them stale
        for group in DERIVED_GROUPS:
            store.remove_group(group)
    from .requirements import requirements_current, requirements_phase

    if "requirements" not in derived and store.has_group("requirements"):
        store.remove_group("requirements")  # it answers requirements no longer asked
        log("requirements: the configuration asks none; the store's requirements group is removed")
    missing = [g for g in derived if not store.has_group(g)]
    if "requirements" in derived and "requirements" not in missing and not requirements_current(config, store):
        log("requirements: the configuration asks other requirements than the store answers; answered again")
        missing.append("requirements")
    final_missing = "falsified" in missing or ("bounds" in missing and not wants["falsified"])
    if "sensitivity" in derived and final_missing and "sensitivity" not in missing:
        missing.append("sensitivity")  # its width shares are those of the final bounds
    if "requirements" in derived and final_missing and "requirements" not in missing:
        missing.append("requirements")  # answered on the final bounds
    if not missing:
        log("bounds: already in the store (each group is written last and whole); nothing to recompute")
        return record
    if set(missing) <= {"sensitivity", "requirements"}:
        if "sensitivity" in missing:
            from .importance import sensitivity_phase

            sensitivity_phase(config, store, record, log)
        if "requirements" in missing:
            requirements_phase(config, store, executor, record, log,
                               evaluate=vertex_evaluator(config, store, executor, record))
        return record

    start = time.perf_counter()
    n = int(store.group_attrs("samples")["n_samples"])
    edges = sample_count_edges(n) if "convergence" in missing else [n]
    nested, n_failed = sampled_sensitivity_bounds(config, store, executor, edges)
    bounds = nested[-1]
    record.failed_samples = n_failed
    if n_failed:
        warnings.warn(f"{n_failed} sample(s) of P_b failed to integrate and are excluded from the bounds "
                      "(see samples/status)", RuntimeWarning, stacklevel=2)
    record.phase("sampled bounds", start)

    evaluate = vertex_evaluator(config, store, executor, record)
    checked: dict = {}  # (group, bounds digest) → what the check found, for this run's store
    oa = None  # Proposition 1 of all of P_b's bounds, once
    if "bounds" in missing:
        start = time.perf_counter()
        S_lower, S_upper = stack_bounds(bounds)
        oa = over_approximate(S_lower, S_upper, pr.box.lower, pr.box.upper, evaluate)
        # the parameter vectors simulated for Proposition 1, of one per bound entry and side (2·T·(n_x + n_y + n_u))
        record.vertices = {"distinct": oa.n_vertices, "one_per_bound": oa.n_naive}
        n_p = len(pr.parameters)
        for sym, _, sl in systems(config):
            pl = np.concatenate([oa.pi_lower[:, sl].reshape(-1, n_p), oa.pi_upper[:, sl].reshape(-1, n_p)])
            record.vertices[sym] = int(len(np.unique(pl, axis=0)))
        record.phase("over-approximation", start)
        attrs = {"failed_samples": n_failed, "vertices": json.dumps(record.vertices)}
        if store.has_group("validation") and not wants["falsified"]:  # else the refinement states it
            attrs["holdout"] = json.dumps(holdout_of(config, store, executor, oa.lower, oa.upper, record, log))
        store.write_group("bounds", bounds_dataset(config, bounds, oa.lower, oa.upper, oa.d),
                          attrs={**attrs, "timings": json.dumps(record.timings)})
    if "convergence" in missing:
        oa = convergence_phase(config, store, executor, edges, nested, evaluate, record, log, checked, oa)
    refined = None
    if "falsified" in missing:
        refined = refinement_phase(config, store, executor, bounds, evaluate, record, log, checked, oa)
    if "sensitivity" in missing:
        from .importance import sensitivity_phase

        sensitivity_phase(config, store, record, log)
    if "requirements" in missing:
        requirements_phase(config, store, executor, record, log, evaluate=evaluate,
                           evidence=refined.V_evidence if refined is not None else None)
    if "guaranteed" in missing:
        guaranteed_phase(config, store, bounds, record, log)
    return record


def guaranteed_phase(config: RunConfig, store: Store, bounds: dict, record: RunRecord, log) -> None:
    """A sound bound of S^x over the whole box (:mod:`sts_core.guaranteed`) beside the sampled one, into
    the ``guaranteed`` group: how wide it is, and up to when it is finite."""
    from sts_core.guaranteed import guaranteed_sensitivity_bounds
    from sts_core.systems.sts.interval import STSIntervalClosedLoop

    start = time.perf_counter()
    pr = config.problem
    g = guaranteed_sensitivity_bounds(STSIntervalClosedLoop(pr.closed_loop), pr.box.lower, pr.box.upper, pr.t_eval,
                                      max_step=config["trust"]["guaranteed_max_step"])
    lo, up = bounds["x"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = (g.S_upper - g.S_lower) / (up - lo)
    ratio = np.where(np.isnan(ratio), np.inf, ratio).reshape(len(pr.t_eval), -1)
    ratio[0] = np.nan  # every width is 0 at t0
    data = {"S_x_lower": g.S_lower, "S_x_upper": g.S_upper, "x_lower": g.x_lower, "x_upper": g.x_upper,
            "width_ratio": np.median(ratio, axis=1)}
    store.write_group("guaranteed", make_dataset(config.schema, "guaranteed", data, pr.t_eval),
                      attrs={"finite_until": g.finite_until, "elapsed": g.elapsed, "n_steps": g.n_steps,
                             "step": g.step, "message": g.message, **record.phase("guaranteed bounds", start)})
    log(f"guaranteed bounds: finite until t = {g.finite_until:g} s ({g.message})")


def _bounds_key(lower: np.ndarray, upper: np.ndarray) -> bytes:
    return hashlib.sha256(np.ascontiguousarray(lower).tobytes() + np.ascontiguousarray(upper).tobytes()).digest()


def check_groups(config: RunConfig, store: Store, executor, groups: list[str], bounds: list, label: str,
                 checked: dict | None = None) -> dict[str, list[Found]]:
    """Every stored trajectory of ``groups`` against each of ``bounds`` [(lower, upper) (T, n_x + n_y + n_u)], chunk
    by chunk as tasks: per group, one :class:`~sts_core.refinement.Found` per bounds. ``checked`` (group, bounds
    digest) → Found, within one run, is read and filled: a group is checked against the same bounds once (the
    refinement's first check is the convergence study's last)."""
    tr = config["trust"]
    checked = {} if checked is None else checked
    keys = [_bounds_key(lo, up) for lo, up in bounds]
    todo = {g: [k for k, key in enumerate(keys) if (g, key) not in checked] for g in groups}
    tasks = [(str(store.path), config.to_json(), g, c, [bounds[k] for k in todo[g]], tr["rtol"], tr["atol"])
             for g in groups if todo[g] for c in range(store.group_attrs(g)["n_chunks"])]
    results = executor.map(check_chunk, tasks, label=label)
    for g in groups:
        mine = [r for t, r in zip(tasks, results) if t[2] == g]
        for j, k in enumerate(todo[g]):
            counts: dict[str, int] = {}
            for r in mine:
                for name, v in r[j]["counts"].items():
                    counts[name] = counts.get(name, 0) + v
            checked[(g, keys[k])] = Found(g, Witnesses.concatenate([r[j]["witnesses"] for r in mine]),
                                          np.concatenate([r[j]["p"] for r in mine]).reshape(-1, len(config.box.names)),
                                          counts)
    return {g: [checked[(g, key)] for key in keys] for g in groups}


def convergence_phase(config: RunConfig, store: Store, executor, edges: list[int], nested: list[dict], evaluate,
                      record: RunRecord, log, checked: dict | None = None, last: OverApproximation | None = None
                      ) -> OverApproximation:
    """Proposition 1 from the first N samples of P_b for each N of ``edges``, and how many box corners
    leave each: whether the sample count sufficed (the ``convergence`` group). ``last``: the one of all
    samples, when computed already; returned."""
    start = time.perf_counter()
    pr = config.description
    oas = [over_approximate(*stack_bounds(b), pr.box.lower, pr.box.upper, evaluate) for b in nested[:-1]]
    oas.append(last if last is not None else over_approximate(*stack_bounds(nested[-1]), pr.box.lower, pr.box.upper,
                                                              evaluate))
    data: dict[str, np.ndarray] = {}
    for sym, _, sl in systems(config):
        data[f"{sym}_lower"] = np.stack([oa.lower[:, sl] for oa in oas])
        data[f"{sym}_upper"] = np.stack([oa.upper[:, sl] for oa in oas])
    if store.has_group("corners"):
        found = check_groups(config, store, executor, ["corners"], [(oa.lower, oa.upper) for oa in oas],
                             "convergence: corners", checked)["corners"]
        for sym in ("x", "y", "u", "any"):
            data[f"corners_leaving_{sym}"] = np.array([f.counts[sym] for f in found], dtype=np.int64)
    ds = make_dataset(config.schema, "convergence", data, pr.t_eval).assign_coords(
        n_samples=np.array(edges, dtype=np.int64))
    n_corners = int(store.group_attrs("corners")["n_samples"]) if store.has_group("corners") else 0
    store.write_group("convergence", ds, attrs={"n_corners": n_corners, **record.phase("convergence in N", start)})
    log("convergence: N = " + ", ".join(str(e) for e in edges)
        + (", corners leaving: " + ", ".join(str(int(v)) for v in data["corners_leaving_any"]) if n_corners else ""))
    return oas[-1]


def _found_record(found: Found, t: np.ndarray, names: tuple[str, ...], top: int = 10) -> dict:
    """What the store keeps of a check: counts, and the worst witnesses with where they leave."""
    w = found.witnesses
    order = np.argsort(-w.excess_relative)[:top]
    return {"n_witnesses": len(w), "counts": found.counts,
            "worst": [{"sample": int(w.index[k]), "t": float(t[w.t[k]]), "component": names[int(w.component[k])],
                       "side": "upper" if w.side[k] > 0 else "lower", "excess": float(w.excess[k]),
                       "excess_relative": float(w.excess_relative[k]), "p": found.p[k].tolist()} for k in order]}


def holdout_record(found: Found, beta: float) -> dict:
    """k of M holdout trajectories leaving x, y, u and any of them, and ε = Bin⁻¹(k, M, β) for each. A
    sample whose integration failed counts as leaving: its trajectory is not known to stay inside."""
    failed = found.counts.get("failed", 0)
    M = found.counts["n"] + failed
    out = {"M": M, "beta": beta, "failed": failed}
    for key in ("x", "y", "u", "any"):
        k = found.counts[key] + failed
        out[key] = {"k": k, "epsilon": holdout_bound(k, M, beta) if M else None}
    return out


def holdout_of(config: RunConfig, store: Store, executor, lower: np.ndarray, upper: np.ndarray, record: RunRecord,
               log) -> dict:
    """Without the refinement: the holdout bound of P_s against the sampled over-approximation (kept as
    the ``bounds`` group's ``holdout`` attribute)."""
    start = time.perf_counter()
    found = check_groups(config, store, executor, ["validation"], [(lower, upper)], "holdout check")["validation"][0]
    rec = holdout_record(found, config["trust"]["beta"])
    record.phase("holdout check", start)
    log(f"holdout: {rec['any']['k']} of {rec['M']} leave the sampled bounds, epsilon = "
        f"{rec['any']['epsilon']:.4g} at beta = {rec['beta']:g}")
    return rec


def refinement_phase(config: RunConfig, store: Store, executor, bounds: dict, evaluate, record: RunRecord, log,
                     checked: dict | None = None, oa: OverApproximation | None = None) -> "Refinement":  # noqa: F821
    """The counterexample-guided loop of :func:`sts_core.refinement.refine` on the stored trajectories
    (P_b and the corners; P_s as the holdout set), with the falsification searches and the witness
    segments as tasks, into the ``falsified`` group with a record of every round."""
    start = time.perf_counter()
    pr = config.description
    f, tr = config["falsification"], config["trust"]
    cfg_json = config.to_json()
    chunk = int(config["sampling"]["chunk_size"])
    known = ["samples"] + (["corners"] if store.has_group("corners") else [])

    def check_known(lower, upper):
        return [fs[0] for fs in check_groups(config, store, executor, known, [(lower, upper)], "check", checked).values()]

    def check_holdout(lower, upper):
        found = check_groups(config, store, executor, ["validation"], [(lower, upper)], "holdout check",
                             checked)["validation"][0]
        return Found("holdout", found.witnesses, found.p, found.counts)

    def sensitivity_bounds(P):
        parts = executor.map(segment_sensitivity_bounds, [(cfg_json, P[k:k + chunk]) for k in range(0, len(P), chunk)],
                             label="witness segments")
        return combine_bounds((p[0] for p in parts), check=False), np.concatenate([p[1] for p in parts])

    def search(st, L, U):
        return executor.map(falsification_start, [(cfg_json, s, L, U) for s in st], label="falsification")

    S_lower, S_upper = stack_bounds(bounds)
    result = refine(S_lower, S_upper, pr.box.lower, pr.box.upper, evaluate=evaluate, check_known=check_known,
                    sensitivity_bounds=sensitivity_bounds, search=search,
                    fallback_starts=lambda r, k: latin_hypercube(pr.box, k, f["seed"] + r),
                    check_holdout=check_holdout if store.has_group("validation") else None,
                    max_rounds=f["max_rounds"], starts=f["starts"], n_segment=f["segment_points"],
                    max_points=f["max_points"], rtol=tr["rtol"], atol=tr["atol"], log=log,
                    together=executor.together, oa=oa)
    t = pr.t_eval
    rec = {
        "converged": result.converged, "time": result.time, "holdout_fed": result.holdout_fed,
        "n_evidence": len(result.P_evidence),
        "n_widened_entries": int(np.sum((result.S_lower < S_lower) | (result.S_upper > S_upper))),
        "n_entries": int(S_lower.size), "max_rounds": f["max_rounds"], "rtol": tr["rtol"], "atol": tr["atol"],
        "rounds": [{"index": r.index, "phase": r.phase, "time": r.time, "n_witnesses": r.n_witnesses,
                    "found": {fd.source: _found_record(fd, t, pr.stacked_names) for fd in r.found},
                    "n_segment_points": r.n_segment_points, "n_search_points": r.n_search_points,
                    "n_widened": r.n_widened, "n_vertices": r.n_vertices,
                    "n_widened_per_component": dict(zip(pr.stacked_names, r.widened_per_output.tolist())),
                    "vertex_corners": corner_indices(config, r.vertices).tolist(),
                    "search_starts": r.search_starts.tolist(),
                    "J_F_t": r.J_F_t.tolist() if r.J_F_t is not None else None,
                    "time_per_time_step": r.time / len(t)} for r in result.rounds],
        "remaining": {fd.source: _found_record(fd, t, pr.stacked_names) for fd in result.remaining},
        "holdout": holdout_record(result.holdout, tr["beta"]) if result.holdout is not None else None,
        "vertices": {"distinct": result.oa.n_vertices, "one_per_bound": result.oa.n_naive},
    }
    record.falsification = {k: v for k, v in rec.items() if k not in ("rounds", "remaining")}
    widened = unstack_bounds(config, result.S_lower, result.S_upper)
    extra = {"p_evidence": result.P_evidence, "evidence_round": result.evidence_round.astype(np.int64)}
    if result.holdout_fed:  # the bounds the holdout set judged, which the final hull contains
        for sym, _, sl in systems(config):
            extra[f"{sym}_held_out_lower"] = result.holdout_lower[:, sl]
            extra[f"{sym}_held_out_upper"] = result.holdout_upper[:, sl]
    store.write_group("falsified", bounds_dataset(config, widened, result.lower, result.upper, result.oa.d, "falsified",
                                                  extra),
                      attrs={"record": json.dumps(rec), **record.phase("refinement", start)})
    log(f"refinement: {len(result.rounds)} round(s), converged: {result.converged}"
        + ("" if result.converged else " — BUDGET EXHAUSTED: known trajectories still leave the bounds")
        + (f"; holdout: {rec['holdout']['any']['k']} of {rec['holdout']['M']} leave, "
           f"epsilon = {rec['holdout']['any']['epsilon']:.4g} at beta = {tr['beta']:g}" if rec["holdout"] else ""))
    return result
