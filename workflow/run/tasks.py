"""The units of work of a run: pure functions of (store path, configuration JSON, chunk index).

Each sample-chunk task integrates its chunk and writes it into the store itself, so nothing waits
in memory; it returns only a small summary. Tasks are deterministic: the same configuration and
chunk give bit-identical data, whichever worker runs them and however often.
"""

from __future__ import annotations

import json
import os
import time
from functools import lru_cache
from typing import Callable

import numpy as np

from sts_core import integrate
from sts_core.bounds import sampled_bounds
from sts_core.description import SYMBOLS
from storage.store import Store

from ..config import RunConfig


_RECEIVED: dict[str, RunConfig] = {}  # configurations the client sent whole (warm_up_run), until first loaded


@lru_cache(maxsize=64)  # a comparison's tasks interleave its designs' configurations
def load_config(config_json: str) -> RunConfig:
    """The configuration (and, lazily, its closed loop) once per process: the one the client sent, if it did."""
    received = _RECEIVED.pop(config_json, None)
    return received if received is not None else RunConfig.from_dict(json.loads(config_json))


def keep_in_process(config: RunConfig) -> None:
    """``config`` as built here, for the tasks that run in this process (a serial run's): its closed loop (for STS
    the Riccati solution, ~0.5 s) is not built a second time from its JSON, as a worker's is not
    (:func:`warm_up_run`). Kept by :func:`load_config`'s cache only (a search's worker meets hundreds of designs)."""
    config_json = config.to_json()
    _RECEIVED[config_json] = config
    load_config(config_json)
    _RECEIVED.pop(config_json, None)  # still there when this process had loaded the configuration already


def packed_config(config: RunConfig) -> bytes | None:
    """``config`` pickled whole, closed loop included, for :func:`warm_up_run`; None if it does not pickle."""
    import pickle

    try:
        return pickle.dumps(config, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # a system holding something unpicklable: each worker builds its own
        return None


def warm_up_run(config_json: str, packed: bytes | None = None, part: int = 0, parts: int = 1) -> None:
    """A worker's first cost of a run (imports, the configuration and its closed loop, its numba kernels),
    paid while the client prepares the store. ``packed`` (:func:`packed_config`): the client's
    configuration, whose closed loop (for STS: the Riccati solution, 0.5 s to redo) the worker then uses as
    it is. The kernels: this worker's share (``part`` of ``parts``) first, :func:`compile_shared`."""
    if packed is not None:
        import pickle

        config = pickle.loads(packed)
        if config.to_json() == config_json:
            _RECEIVED[config_json] = config
    compile_shared(load_config(config_json), part, parts)


def warm_up_drawing(dpi: int) -> None:
    """A worker's first cost of drawing (Matplotlib's import, fonts, the mathtext parser), paid while the
    client reads the store for the report."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    fig.subplots().set_title(r"$[\underline{r^x}(t), \overline{r^x}(t)]$")
    FigureCanvasAgg(fig)
    fig.savefig(io.BytesIO(), dpi=dpi, format="png")


def limit_threads(n: int | None) -> None:
    """Numba threads per task: 1 inside a worker of a multi-worker cluster, all cores when serial."""
    import numba

    numba.set_num_threads(max(1, min(n or numba.config.NUMBA_NUM_THREADS, numba.config.NUMBA_NUM_THREADS)))


def simulate(config: RunConfig, p: np.ndarray, sensitivities: bool, t_eval: np.ndarray | None = None):
    """The closed loop (and its sensitivities) at parameters p on the description's grid or ``t_eval``, with
    the ``[integration]`` section's options."""
    d, integ = config.description, config["integration"]
    return integrate(d.system, p, d.t_eval if t_eval is None else t_eval, sensitivities=sensitivities,
                     **{k: integ[k] for k in ("rtol", "atol", "method", "error_control")})


def outputs_and_inputs(config: RunConfig, x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """y = ζ(x, p) (`eq:static system y`) and u = K(t, x, p) (`eq:static system u`) on the time grid."""
    d = config.description
    return d.output_map(x, p), d.input_map(x, p)


def run_chunk(store_path: str, config_json: str, group: str, chunk: int, threads: int | None = 1) -> dict:
    """Integrate one chunk of ``group`` ("samples": with sensitivities; "validation"/"corners": without)
    and write it, data first, completion record last."""
    limit_threads(threads)
    started, start = time.time(), time.perf_counter()
    config = load_config(config_json)
    store = Store.open_or_create(store_path, config.identity, config.hash, version="")
    region = store.chunk_slice(group, chunk)
    p = store.read_region(group, "p", region)  # this chunk's region only: constant cost in the store's size
    sol = simulate(config, p, sensitivities=(group == "samples"))
    data = {"x": sol.x, "status": sol.status.astype("i1")}
    if group == "samples":
        data["S_x"] = sol.S_x
        data.update(chunk_summaries(config, sol.x, sol.S_x, p, sol.status))
    else:
        data["y"], data["u"] = outputs_and_inputs(config, sol.x, p)
    store.write_chunk(group, chunk, data)
    return {"group": group, "chunk": chunk, "samples": len(p), "failed": int(np.sum(sol.status != 0)),
            "steps": sol.n_steps, "rhs": sol.n_rhs, "started": started, "seconds": time.perf_counter() - start,
            "pid": os.getpid()}


def systems(config: RunConfig) -> tuple[tuple[str, str, slice], ...]:
    """(symbol, dimension, slice of the stacked [x, y, u]) for x, y and u, from the description."""
    sl = config.description.slices
    return tuple((sym, dim, sl[sym]) for sym, dim in SYMBOLS)


def chunk_summaries(config: RunConfig, x: np.ndarray, S_x: np.ndarray, p: np.ndarray, status: np.ndarray
                    ) -> dict[str, np.ndarray]:
    """What the reductions over P_b need of one chunk, stored with it, so that no sensitivity is read back
    (the 100,000-sample store holds 20 GB of S_x): the sampled bounds of S^x, S^y and S^u
    (`eq:SamplingApproach`) over the chunk's successful samples ("S_x_chunk_lower", ...; the bounds over
    any set of whole chunks are their elementwise min and max), and the sums of
    :func:`sts_core.global_sensitivity.chunk_moments` ("x_chunk_moments", "S_x_chunk_moments",
    "S_x_chunk_gram", ...; those of any set of chunks are their sums)."""
    from sts_core.global_sensitivity import CROSS_MOMENTS, VALUE_MOMENTS, chunk_moments

    d = config.description
    S = _stacked(config, x, S_x, p, status)
    lower, upper = sampled_bounds(S, axis=0, check=False)
    m = chunk_moments(d.values(x, p), S, p, reference_values(config), d.box.nominal, ok=status == 0)
    out = {}
    for sym, sl in d.slices.items():
        out[f"S_{sym}_chunk_lower"], out[f"S_{sym}_chunk_upper"] = lower[:, sl], upper[:, sl]
        out[f"{sym}_chunk_moments"] = np.stack([getattr(m, f)[:, sl] for f in VALUE_MOMENTS.values()])
        out[f"S_{sym}_chunk_moments"] = np.stack([getattr(m, f)[:, sl] for f in CROSS_MOMENTS.values()])
        out[f"S_{sym}_chunk_gram"] = m.gram[sl]
    return out


def reference_values(config: RunConfig) -> np.ndarray:
    """[x̂, ŷ, û] (T, n_x + n_y + n_u): the description's reference, from which the moments' deviations are taken."""
    ref = config.description.reference
    return np.concatenate([ref["x_hat"], ref["y_hat"], ref["u_hat"]], axis=1)


def _stacked(config: RunConfig, x: np.ndarray, S_x: np.ndarray, p: np.ndarray, status: np.ndarray) -> np.ndarray:
    """[S^x; S^y; S^u] (k, T, n_x + n_y + n_u, n_p), NaN rows where the integration failed."""
    S = config.description.stacked_sensitivities(x, S_x, p)
    S[status != 0] = np.nan
    return S


def kernel_pieces(config: RunConfig) -> dict[str, Callable[[], object]]:
    """The numba kernels a worker of a run of ``config`` calls, in pieces that compile apart, each a call
    that compiles it (or loads it from numba's cache). A system with compiled stages and schedule: the step
    loop (:func:`sts_core.sensitivity.compile_step_loop`), f_cl's callback, the schedule's, the sensitivity
    right-hand side's, and the checks' and the report's passes over trajectories; any other: one sample
    without sensitivities, one with, the checks."""
    from sts_core.sensitivity import compile_step_loop

    d = config.description
    one, short = d.box.nominal[None, :], d.t_eval[:3]
    system = d.system

    def checks() -> None:
        from sts_core.validation import containment, witnesses

        witnesses(np.zeros((1, 2, 1)), np.zeros((2, 1)), np.ones((2, 1)))
        containment(np.zeros((1, 2, 1)), np.zeros((2, 1)), np.ones((2, 1)))

    if getattr(type(system), "compiled_stages", None) is None or getattr(type(system), "compiled_schedule", None) is None:
        return {"simulation": lambda: simulate(config, one, False, short),
                "sensitivities": lambda: simulate(config, one, True, short), "checks": checks}
    # in this order the two halves of a two-worker share cost about the same (STS, empty cache: step loop 5.6 s,
    # f_cl's callback 1.6 s; the schedule's 3.0 s, the sensitivity callback 3.4 s, the checks 1.1 s)
    return {"step loop": compile_step_loop, "simulation callback": lambda: system.compiled_stages[0],
            "schedule": lambda: system.compiled_schedule, "sensitivity callback": lambda: system.compiled_stages[1],
            "checks": checks}


def compile_kernels(config: RunConfig) -> dict[str, float]:
    """Every numba kernel a run of ``config`` calls, compiled into numba's cache (or loaded from it), and the
    seconds each part took: the pieces of :func:`kernel_pieces` (a worker's tasks: one sample, the
    one-thread path), then a batch with and without sensitivities on all threads (an in-process run: the
    threaded step). ``make install`` does it (``sts-reach compile``), so that the first run's processes load
    the kernels instead of compiling them."""
    from sts_core.sensitivity import PARALLEL_MIN_BATCH

    d = config.description
    out = {}
    for name, piece in kernel_pieces(config).items():
        begin = time.perf_counter()
        piece()
        out[name] = round(time.perf_counter() - begin, 3)
    begin = time.perf_counter()
    for sensitivities in (False, True):
        simulate(config, np.tile(d.box.nominal, (PARALLEL_MIN_BATCH, 1)), sensitivities, d.t_eval[:3])
    out["in-process batch"] = round(time.perf_counter() - begin, 3)
    return out


def compile_shared(config: RunConfig, part: int = 0, parts: int = 1) -> dict[str, str]:
    """The pieces of :func:`kernel_pieces`, rotated to start at this process's share (``part`` of
    ``parts``), each under a lock file that the processes of this machine share: on an empty numba cache
    (a first run without ``sts-reach compile``) the workers compile each piece once between them, side by
    side, and load the others' from the cache, where each compiled every piece (15 s for the STS system
    here). A piece that another process is compiling is left for last, then waited for and loaded. On a
    filled cache every piece loads. Returns piece → "ran" (taken at once) or "waited". Without
    ``fcntl`` (Windows) the pieces run in order, each process compiling what it lacks."""
    import contextlib
    import hashlib
    import os
    import tempfile
    from pathlib import Path

    import numba

    try:
        import fcntl
    except ImportError:
        fcntl = None
    pieces = list(kernel_pieces(config).items())
    k = part * len(pieces) // max(parts, 1)
    pieces = pieces[k:] + pieces[:k]
    if fcntl is not None:
        key = hashlib.sha256(f"{numba.config.CACHE_DIR}|{Path(__file__).resolve().parent}|{config.description.name}"
                             .encode()).hexdigest()[:16]
        folder = Path(tempfile.gettempdir()) / f"sts-reach-compile-{os.getuid()}"
        folder.mkdir(exist_ok=True)

    def locked(name: str, wait: bool):
        """The lock of piece ``name`` held (None if another process holds it and not ``wait``)."""
        if fcntl is None:
            return contextlib.nullcontext(True)
        lock = open(folder / f"{key}-{name.replace(' ', '-')}.lock", "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            lock.close()
            return contextlib.nullcontext(None)
        return lock  # released when closed

    out: dict[str, str] = {}
    later = []
    for name, piece in pieces:
        with locked(name, wait=False) as held:
            if held is None:  # another process is compiling it
                later.append((name, piece))
                continue
            piece()
            out[name] = "ran"
    for name, piece in later:
        with locked(name, wait=True):
            piece()
            out[name] = "waited"
    return out


def simulate_vertices(config_json: str, vertices: np.ndarray, threads: int | None = 1) -> np.ndarray:
    """Closed-loop states at parameter vertices, (m, T, n_x) (Φ^x at π of Proposition 1)."""
    limit_threads(threads)
    config = load_config(config_json)
    sol = simulate(config, vertices, sensitivities=False)
    if np.any(sol.status != 0):
        bad = vertices[sol.status != 0]
        raise RuntimeError(f"closed-loop simulation failed at {len(bad)} vertex parameter vector(s), e.g. {bad[0].tolist()}")
    return sol.x


def stacked_sensitivities(config_json: str, P: np.ndarray, threads: int | None = 1) -> tuple[np.ndarray, np.ndarray]:
    """[S^x; S^y; S^u] (k, T, n_x + n_y + n_u, n_p) at parameters P (k, n_p), what falsification searches over, and the
    values [x, y, u] (k, T, n_x + n_y + n_u) of the same trajectories (known trajectories from then on).

    NaN rows for a failed integration (falsification records them and goes on).
    """
    limit_threads(threads)
    config = load_config(config_json)
    sol = simulate(config, P, sensitivities=True)
    V = config.description.values(sol.x, P)
    V[sol.status != 0] = np.nan
    return _stacked(config, sol.x, sol.S_x, P, sol.status), V


def segment_sensitivity_bounds(config_json: str, P: np.ndarray, threads: int | None = 1
                               ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The elementwise min and max of [S^x; S^y; S^u] over the points P (`eq:SamplingApproach`; failed ones
    skipped), and their values [x, y, u] (k, T, n_x + n_y + n_u), NaN rows where the integration failed:
    what the refinement needs of a batch of witness-segment points, 0.5 MB of bounds instead of their full
    sensitivities (0.5 MB each)."""
    S, V = stacked_sensitivities(config_json, P, threads)
    return sampled_bounds(S, axis=0, check=False), V


def chunk_values(config: RunConfig, store: Store, group: str, chunk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p, status and [x, y, u] (k, T, n_x + n_y + n_u) of one stored chunk (y and u computed for P_b,
    which stores x and S_x only); NaN rows where the integration failed."""
    region = store.chunk_slice(group, chunk)
    p = store.read_region(group, "p", region)
    status = store.read_region(group, "status", region)
    x = store.read_region(group, "x", region)
    if group == "samples":
        V = config.description.values(x, p)
    else:
        V = np.concatenate([x, store.read_region(group, "y", region), store.read_region(group, "u", region)], axis=2)
    V[status != 0] = np.nan
    return p, status, V


def check_chunk(store_path: str, config_json: str, group: str, chunk: int, bounds: list, rtol: float,
                atol: float, threads: int | None = 1) -> list[dict]:
    """The trajectories of one chunk of ``group`` that leave each of ``bounds`` [(lower, upper) (T, n_v)]:
    per bounds, the witnesses (global sample indices) with their parameters, and the number of valid
    samples leaving each of x, y, u and any of them."""
    from sts_core.validation import excess, tolerance, witnesses


    limit_threads(threads)
    config = load_config(config_json)
    store = Store.open_or_create(store_path, config.identity, config.hash, version="")
    region = store.chunk_slice(group, chunk)
    p, status, V = chunk_values(config, store, group, chunk)
    out = []
    for lower, upper in bounds:
        w = witnesses(V, lower, upper, rtol=rtol, atol=atol)
        with np.errstate(invalid="ignore"):
            outside = excess(V[w.index], lower, upper, tolerance(lower, upper, rtol, atol)) > 0  # witnesses only
        counts = {"n": int(np.sum(status == 0)), "failed": int(np.sum(status != 0)), "any": len(w)}
        for sym, _, sl in systems(config):
            counts[sym] = int(np.sum(outside[:, :, sl].any(axis=(1, 2))))
        out.append({"witnesses": w.shifted(region.start), "p": p[w.index], "counts": counts})
    return out


def falsification_start(config_json: str, start: np.ndarray, S_lower: np.ndarray, S_upper: np.ndarray,
                        threads: int | None = 1):
    """One multi-start local search of the falsification (a task): see :func:`sts_core.falsification.local_search`."""
    from functools import partial

    from sts_core.falsification import local_search

    limit_threads(threads)
    config = load_config(config_json)
    f = config["falsification"]
    box = config.description.box
    return local_search(partial(stacked_sensitivities, config_json, threads=threads), start, S_lower, S_upper,
                        box.lower, box.upper,
                        maxiter=f["max_iterations"], max_calls=f["max_calls"])


def trajectory_hull(store_path: str, config_json: str, threads: int | None = 1) -> dict[str, np.ndarray]:
    """The Monte Carlo hull of a run's sampled trajectories: elementwise min and max of [x, y, u] over
    the successful samples of P_b and P_s, chunk by chunk; {"x_lower": (T, n_x), ...}."""

    limit_threads(threads)
    config = load_config(config_json)
    store = Store.open_or_create(store_path, config.identity, config.hash, version="")
    lower = upper = None
    for group in ("samples", "validation"):
        if not store.has_group(group):
            continue
        for chunk in range(store.group_attrs(group)["n_chunks"]):
            _, status, V = chunk_values(config, store, group, chunk)
            V = V[status == 0]
            if not len(V):
                continue
            lo, up = V.min(axis=0), V.max(axis=0)
            lower = lo if lower is None else np.minimum(lower, lo)
            upper = up if upper is None else np.maximum(upper, up)
    return {f"{sym}_{side}": b[:, sl] for sym, _, sl in systems(config) for side, b in (("lower", lower), ("upper", upper))}


def group_containment(store_path: str, group: str, bounds: dict, rtol: float, atol: float,
                      threads: int | None = None) -> dict:
    """:func:`workflow.report.summary.containment_of` of a stored group (the report's, as a task)."""
    from storage.store import open_group

    from ..report.summary import containment_of

    return containment_of(open_group(store_path, group), bounds, rtol=rtol, atol=atol)


def render_built(build, args: tuple, dpi: int, threads: int | None = None) -> dict[str, bytes]:
    """The figures ``build(*args)`` returns (file name → Figure) drawn as PNG bytes: figures built on a worker
    from their data (the report's :class:`~workflow.report.report._SensitivityFigures`)."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    out = {}
    for name, figure in build(*args).items():
        FigureCanvasAgg(figure)
        buffer = io.BytesIO()
        figure.savefig(buffer, dpi=dpi, format="png")
        out[name] = buffer.getvalue()
    return out


def render_png(figure: bytes, dpi: int, threads: int | None = None) -> bytes:
    """A pickled matplotlib figure drawn as PNG bytes: the report's figures are drawn on the cluster's
    idle workers while the client builds the next, and written by the client (a remote worker need not
    see the report folder)."""
    import io
    import pickle

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figure = pickle.loads(figure)
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, dpi=dpi, format="png")
    return buffer.getvalue()


def trajectory_values(config_json: str, P: np.ndarray, threads: int | None = 1) -> np.ndarray:
    """[x, y, u] (k, T, n_x + n_y + n_u) of the closed loop at parameters P, NaN rows where the integration failed."""
    limit_threads(threads)
    config = load_config(config_json)
    sol = simulate(config, P, sensitivities=False)
    V = config.description.values(sol.x, P)
    V[sol.status != 0] = np.nan
    return V


def requirement_chunk(store_path: str, config_json: str, group: str, chunk: int, threads: int | None = 1) -> dict:
    """The robustness of every requirement on each trajectory of one stored chunk (:func:`sts_core.requirements.robustness`):
    per requirement (rows) and sample (columns) ρ (NaN where the integration failed), the output-time index and the
    binding limit where it is decided, and the value there; with the chunk's first sample index."""
    from sts_core.requirements import robustness

    limit_threads(threads)
    config = load_config(config_json)
    store = Store.open_or_create(store_path, config.identity, config.hash, version="")
    _, _, V = chunk_values(config, store, group, chunk)
    ref, t = reference_values(config), config.description.t_eval
    found = [robustness(req, V, ref, t) for req in config.requirements]
    return {"start": store.chunk_slice(group, chunk).start,
            **{key: np.stack([getattr(r, key) for r in found]) for key in ("rho", "t", "side", "v")}}


def requirement_search(config_json: str, name: str, starts: np.ndarray, threads: int | None = 1):
    """The counterexample search of one requirement (:func:`sts_core.requirements.search_counterexample`) from
    ``starts``, its simulations with sensitivities in this process."""
    from sts_core.requirements import search_counterexample

    limit_threads(threads)
    config = load_config(config_json)
    req = next(r for r in config.requirements if r.name == name)
    d, tr = config.description, config["trust"]
    return search_counterexample(req, lambda P: stacked_sensitivities(config_json, P, threads)[::-1], starts,
                                 d.box.lower, d.box.upper, reference_values(config), d.t_eval, budget=req.budget,
                                 rtol=tr["rtol"], atol=tr["atol"])
