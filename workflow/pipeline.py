"""The whole analysis as a plan of tasks over chunks (SPEC section 2):

sample chunks (integration with sensitivities) and validation chunks → the store → lazy sampled
bounds (xarray on the dask-backed store) → distinct vertices → vertex simulations → Proposition 1
for x, y and u → falsification starts → widened bounds → containment → the ``bounds`` and
``falsified`` groups. Re-running recomputes only what the store lacks; results are identical.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import xarray as xr

from sts_core import latin_hypercube, output_sensitivity, zeta
from sts_core.closed_loop import input_sensitivity
from sts_core.bounds import combine_bounds, sampled_bounds
from sts_core.falsification import Falsification, falsify
from sts_core.overapprox import OverApproximation, over_approximate
from storage.lock import RunLock
from storage.store import Store, make_dataset

from .config import RunConfig
from .tasks import falsification_start, outputs_and_inputs, run_chunk, simulate_vertices

SYSTEMS = (("x", "state", slice(0, 6)), ("y", "output", slice(6, 10)), ("u", "input", slice(10, 14)))
VERTEX_CHUNK = 256
BOUNDS_WINDOW = 64  # sample chunks per graph of the sampled bounds


def package_version() -> str:
    try:
        return version("sts-reach")
    except PackageNotFoundError:
        return "unknown"


@dataclass
class RunRecord:
    """What a run did: wall time per phase, tasks computed, failures, vertex counts."""

    timings: dict[str, float] = field(default_factory=dict)
    computed_chunks: dict[str, list[int]] = field(default_factory=dict)
    failed_samples: int = 0
    vertices: dict[str, int] = field(default_factory=dict)
    falsification: dict | None = None
    task_summaries: list[dict] = field(default_factory=list, repr=False)

    def phase(self, name: str, start: float) -> None:
        self.timings[name] = round(time.perf_counter() - start, 3)


def open_store(config: RunConfig, store_path: str | Path) -> Store:
    return Store.open_or_create(store_path, config.data, config.hash, package_version())


def prepare_store(config: RunConfig, store: Store) -> None:
    """The reference group and the templates of every sample group, before any compute."""
    pr = config.problem
    t = pr.t_eval
    s = config["sampling"]
    if not store.has_group("reference"):
        x_hat, u_hat, K = pr.closed_loop.schedule(t)
        store.write_group("reference", make_dataset("reference", {
            "x_hat": x_hat, "u_hat": u_hat, "y_hat": zeta(x_hat, pr.box.nominal), "K_lqr": K,
            "p_hat": pr.box.nominal, "p_lower": pr.box.lower, "p_upper": pr.box.upper}, t))
    T = len(t)
    store.init_sample_group("samples", latin_hypercube(pr.box, s["samples"], s["seed"]), t, s["chunk_size"],
                            {"x": (T, 6), "S_x": (T, 6, 12)})
    sim = {"x": (T, 6), "y": (T, 4), "u": (T, 4)}
    if s["validation_samples"]:
        store.init_sample_group("validation", latin_hypercube(pr.box, s["validation_samples"], s["validation_seed"]),
                                t, s["simulation_chunk_size"], sim)
    if s["corners"]:
        store.init_sample_group("corners", pr.box.corners(), t, s["simulation_chunk_size"], sim)


def sample_groups(config: RunConfig) -> list[str]:
    s = config["sampling"]
    return ["samples"] + (["validation"] if s["validation_samples"] else []) + (["corners"] if s["corners"] else [])


def pending_chunks(store: Store, groups: list[str]) -> dict[str, list[int]]:
    """Chunks to compute: no completion record, or marked complete but damaged on disk."""
    out = {}
    for group in groups:
        done = store.completed(group)
        damaged = store.damaged_chunks(group, np.flatnonzero(done))
        if damaged:
            store.invalidate_chunks(group, damaged)
        out[group] = sorted(set(np.flatnonzero(~done).tolist()) | set(damaged))
    return out


def lazy_sensitivities(config: RunConfig, store: Store, samples: slice = slice(None)
                       ) -> tuple[xr.DataArray, xr.DataArray, xr.DataArray]:
    """S^x, S^y (`eq:sensitivity y`) and S^u (`eq:sensitivity u reduced`) of the successful samples
    among ``samples``, lazily over the store's chunks (the graph covers those chunks only)."""
    ds = store.open("samples").isel(sample=samples)
    ok = ds["status"] == 0
    S_x = ds["S_x"].where(ok)
    S_y = xr.apply_ufunc(
        lambda x, S, p: output_sensitivity(x, S, p[:, None, :]), ds["x"], S_x, ds["p"],
        input_core_dims=[["time", "state"], ["time", "state", "param"], ["param"]],
        output_core_dims=[["time", "output", "param"]], dask="parallelized", output_dtypes=[float],
        dask_gufunc_kwargs={"output_sizes": {"output": 4}})
    reference = store.open("reference")
    S_y = S_y.assign_coords(output=reference["output"])
    K = reference["K_lqr"].values
    S_u = xr.apply_ufunc(
        lambda S: input_sensitivity(K, S), S_x, input_core_dims=[["time", "state", "param"]],
        output_core_dims=[["time", "input", "param"]], dask="parallelized", output_dtypes=[float],
        dask_gufunc_kwargs={"output_sizes": {"input": 4}}).assign_coords(input=reference["input"])
    return S_x, S_y, S_u


def sampled_sensitivity_bounds(config: RunConfig, store: Store, executor) -> tuple[dict, int]:
    """Sampled bounds of S^x, S^y and S^u (`eq:SamplingApproach`), reduced on the cluster out of core,
    window by window of BOUNDS_WINDOW sample chunks: each window's graph has a fixed size, so the
    client's (and the scheduler's) memory does not grow with the number of samples."""
    store.open_complete("samples")  # refuses an incomplete group
    status = store.read_region("samples", "status", slice(None))
    step = BOUNDS_WINDOW * int(store.group_attrs("samples")["chunk_size"])
    parts: list[list] = []
    for start in range(0, len(status), step):
        lazy = lazy_sensitivities(config, store, slice(start, start + step))
        parts.append(executor.compute(*[b for S in lazy for b in sampled_bounds(S, "sample", check=False)]))
    n_failed = int(np.sum(status != 0))
    bounds = {sym: combine_bounds((p[2 * k], p[2 * k + 1]) for p in parts) for k, (sym, _, _) in enumerate(SYSTEMS)}
    return bounds, n_failed


def stack_bounds(bounds: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """[S^x; S^y; S^u] bounds stacked along the output axis: (T, 14, 12)."""
    lower = np.concatenate([bounds[s][0] for s, _, _ in SYSTEMS], axis=1)
    upper = np.concatenate([bounds[s][1] for s, _, _ in SYSTEMS], axis=1)
    return lower, upper


def vertex_evaluator(config: RunConfig, executor, record: RunRecord):
    """evaluate(vertices) → [x, ζ(x,π), K(t,x,π)] (m, T, 14): the vertex simulations as tasks."""

    def evaluate(vertices: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        pieces = [(config.to_json(), vertices[k:k + VERTEX_CHUNK]) for k in range(0, len(vertices), VERTEX_CHUNK)]
        x = np.concatenate(executor.map(simulate_vertices, pieces, label="vertex simulations"))
        y, u = outputs_and_inputs(config, x, vertices)
        record.phase("vertex simulations", start)
        return np.concatenate([x, y, u], axis=2)

    return evaluate


def bounds_dataset(t: np.ndarray, bounds: dict, oa: OverApproximation) -> xr.Dataset:
    data = {}
    for sym, _, sl in SYSTEMS:
        data[f"S_{sym}_lower"], data[f"S_{sym}_upper"] = bounds[sym]
        data[f"{sym}_lower"], data[f"{sym}_upper"] = oa.lower[:, sl], oa.upper[:, sl]
        data[f"{sym}_tight"] = np.all(oa.d[:, sl] == 0, axis=(1, 2)).astype("i1")
    return make_dataset("bounds", data, t)


def run_analysis(config: RunConfig, store_path: str | Path, executor, log=print) -> RunRecord:
    """The paper's analysis into ``store_path``; resumes whatever is already there. One run at a time
    per store (a lock that a dead run does not leave behind)."""
    store = open_store(config, store_path)
    with RunLock(store.path):
        return _run_analysis(config, store, executor, log)


def _run_analysis(config: RunConfig, store: Store, executor, log) -> RunRecord:
    record = RunRecord()
    start = time.perf_counter()
    pr = config.problem
    pr.closed_loop  # the reference, its table and the Riccati solve, timed here
    prepare_store(config, store)
    record.phase("reference and LQR", start)

    start = time.perf_counter()
    groups = sample_groups(config)
    pending = pending_chunks(store, groups)
    record.computed_chunks = pending
    n_total = sum(store.group_attrs(g)["n_chunks"] for g in groups)
    n_todo = sum(len(v) for v in pending.values())
    log(f"integrations: {n_todo} of {n_total} chunks to compute " + ", ".join(f"{g}: {len(v)}" for g, v in pending.items()))
    tasks = [(str(store.path), config.to_json(), g, c) for g, chunks in pending.items() for c in chunks]
    results = executor.map(run_chunk, tasks, label="integrations")
    record.phase("integrations", start)
    record.task_summaries = results

    done = store.has_group("bounds") and not any(pending.values())
    wants_falsification = config["falsification"]["enabled"]
    if done and (store.has_group("falsified") or not wants_falsification):
        log("bounds: already in the store (each group is written last and whole); nothing to recompute")
        return record
    if done:
        bounds_ds = store.open("bounds").load()
        bounds = {sym: (bounds_ds[f"S_{sym}_lower"].values, bounds_ds[f"S_{sym}_upper"].values) for sym, _, _ in SYSTEMS}
        falsification_phase(config, store, executor, bounds, record, log)
        return record

    start = time.perf_counter()
    bounds, n_failed = sampled_sensitivity_bounds(config, store, executor)
    record.failed_samples = n_failed
    if n_failed:
        warnings.warn(f"{n_failed} sample(s) of P_b failed to integrate and are excluded from the bounds "
                      "(see samples/status)", RuntimeWarning, stacklevel=2)
    record.phase("sampled bounds", start)

    start = time.perf_counter()
    S_lower, S_upper = stack_bounds(bounds)
    oa = over_approximate(S_lower, S_upper, pr.box.lower, pr.box.upper, vertex_evaluator(config, executor, record))
    record.vertices = {"distinct": oa.n_vertices, "naive": oa.n_naive}
    for sym, _, sl in SYSTEMS:
        pl = np.concatenate([oa.pi_lower[:, sl].reshape(-1, 12), oa.pi_upper[:, sl].reshape(-1, 12)])
        record.vertices[sym] = int(len(np.unique(pl, axis=0)))
    record.phase("over-approximation", start)
    store.write_group("bounds", bounds_dataset(pr.t_eval, bounds, oa),
                      attrs={"failed_samples": n_failed, "vertices": json.dumps(record.vertices),
                             "timings": json.dumps(record.timings)})
    if wants_falsification:
        falsification_phase(config, store, executor, bounds, record, log)
    return record


def falsification_record(result: Falsification) -> dict:
    """What the report and the store keep of a falsification: per round J_F(t) and the time."""
    return {
        "converged": result.converged, "time": result.time, "n_samples": result.n_samples,
        "rounds": [{"J_F_t": r.J_F_t.tolist(), "time": r.time, "time_per_time_step": r.time_per_time_step,
                    "J_best": r.J_best.tolist(), "start_times": r.start_times.tolist(),
                    "n_violating": r.n_violating, "n_failed": r.n_failed, "n_widened": r.n_widened}
                   for r in result.rounds],
    }


def falsification_phase(config: RunConfig, store: Store, executor, bounds: dict, record: RunRecord, log) -> None:
    """Search the box for sensitivities of [S^x; S^y; S^u] outside the sampled bounds (the paper's J_F,
    over every time at once), widen them, and redo Proposition 1 into the ``falsified`` group."""
    start = time.perf_counter()
    pr = config.problem
    f = config["falsification"]
    S_lower, S_upper = stack_bounds(bounds)
    cfg_json = config.to_json()

    def starts(r: int) -> np.ndarray:
        return latin_hypercube(pr.box, f["starts"], f["seed"] + r)

    def map_starts(st, L, U):
        return executor.map(falsification_start, [(cfg_json, s, L, U) for s in st], label="falsification")

    result = falsify(None, starts, S_lower, S_upper, pr.box, max_rounds=f["max_rounds"], map_starts=map_starts)
    rec = falsification_record(result)
    n_widened = int(np.sum((result.S_lower < S_lower) | (result.S_upper > S_upper)))
    rec["n_widened_entries"] = n_widened
    rec["n_entries"] = int(S_lower.size)
    log(f"falsification: {sum(r['n_violating'] for r in rec['rounds'])} violating sample(s), "
        f"{n_widened} of {S_lower.size} bound entries widened, converged: {result.converged}")
    record.phase("falsification", start)
    start = time.perf_counter()
    widened = {sym: (result.S_lower[:, sl], result.S_upper[:, sl]) for sym, _, sl in SYSTEMS}
    oa = over_approximate(result.S_lower, result.S_upper, pr.box.lower, pr.box.upper,
                          vertex_evaluator(config, executor, record))
    rec["vertices"] = {"distinct": oa.n_vertices, "naive": oa.n_naive}
    record.falsification = {k: v for k, v in rec.items() if k != "rounds"}
    record.phase("falsified over-approximation", start)
    store.write_group("falsified", bounds_dataset(pr.t_eval, widened, oa), attrs={"record": json.dumps(rec)})
