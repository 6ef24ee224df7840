"""``sts-reach bench``: where the time goes, as JSON (speed and memory are measured
here, not in timed tests). Quote medians and ratios: these machines are shared and noisy."""

from __future__ import annotations

import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from .config import RunConfig


def _own_peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_rss_mib() -> dict[str, float]:
    own = _own_peak_rss_mib()
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {"this_process": round(own, 1), "largest_child": round(children, 1)}


def _timed(fn, repeats: int = 1):
    times, out = [], None
    for _ in range(repeats):
        start = (time.perf_counter(), time.process_time())
        out = fn()
        times.append((time.perf_counter() - start[0], time.process_time() - start[1]))
    wall = float(np.median([t[0] for t in times]))
    cpu = float(np.median([t[1] for t in times]))
    return out, {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "repeats": repeats}


def scipy_baseline(config: RunConfig, n: int = 2) -> dict:
    """Per-sample ``solve_ivp`` (DOP853, same tolerances) of [x; vec S], through the same compiled RHS."""
    from sts_core import latin_hypercube

    pr = config.problem
    cl = pr.closed_loop
    P = latin_hypercube(pr.box, n, 99)
    y0 = np.concatenate([cl.x0, np.zeros(72)])
    start = time.perf_counter()
    nfev = 0
    for p in P:
        sol = solve_ivp(lambda t, y: cl.sensitivity_rhs(cl.schedule(np.array(t)), y[None], p[None])[0],
                        (0.0, pr.tf), y0, method="DOP853", t_eval=pr.t_eval, rtol=pr.rtol, atol=pr.atol)
        nfev += sol.nfev
    per_sample = (time.perf_counter() - start) / n
    return {"samples": n, "seconds_per_sample": round(per_sample, 3), "rhs_per_sample": nfev // n}


def profile_chunk(config: RunConfig, top: int = 12) -> list[dict]:
    """cProfile of one sample chunk's integration (the hot stage), one thread, its kernels loaded first:
    the functions with the most own time."""
    import cProfile
    import pstats

    chunk = _one_chunk(config, config["sampling"]["chunk_size"])
    _one_chunk(config, 2)()
    prof = cProfile.Profile()
    prof.runcall(chunk)
    stats = pstats.Stats(prof).stats
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    return [{"function": f"{Path(f).name}:{line}({name})", "calls": int(nc), "own_s": round(tt, 4), "cumulative_s": round(ct, 4)}
            for (f, line, name), (_, nc, tt, ct, _) in rows]


class _RSSPoller:
    """Peak resident memory of this process, sampled every ``interval`` seconds while in the block."""

    def __init__(self, interval: float = 0.5):
        import threading

        import psutil

        self._proc, self._interval, self.peak = psutil.Process(), interval, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._proc.memory_info().rss)
            self._stop.wait(self._interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def task_statistics(summaries: list[dict]) -> dict[str, dict]:
    """Per sample group: tasks, median task seconds and milliseconds per sample (the per-chunk cost
    that makes the whole cost linear in the sample count, or not), also over the first and the last
    third of the group's tasks by start time (a drift there is the code's, or the machine's: compare
    ``machine_check``)."""
    out = {}
    for group in sorted({s["group"] for s in summaries}):
        rows = sorted((s for s in summaries if s["group"] == group), key=lambda s: s["started"])
        sec = np.array([s["seconds"] for s in rows])
        per = 1000 * np.array([s["seconds"] / s["samples"] for s in rows])
        third = max(1, len(rows) // 3)
        out[group] = {"tasks": len(rows), "samples": int(sum(s["samples"] for s in rows)),
                      "median_task_s": round(float(np.median(sec)), 3),
                      "median_ms_per_sample": round(float(np.median(per)), 2),
                      "median_ms_per_sample_first_third": round(float(np.median(per[:third])), 2),
                      "median_ms_per_sample_last_third": round(float(np.median(per[-third:])), 2),
                      "steps_median": int(np.median([s["steps"] for s in rows]))}
    return out


MACHINE_CHECK = "scipy solve_ivp DOP853 of Van der Pol (mu = 5) over 0-300 s, rtol 1e-10, NumPy rhs; median of 3"


def machine_check(repeats: int = 3) -> float:
    """Median seconds of a pinned workload with no sts-reach code in it, so that its figure follows
    the machine and never the code being measured: SciPy's ``solve_ivp`` (DOP853, rtol 1e-10) of the
    Van der Pol oscillator (μ = 5) over 0–300 s, a NumPy right-hand side (79,562 evaluations, the
    Python-and-NumPy mix of a run). Timed at the start and at the end of the benchmark, and beside
    every fresh run: figures from different hours or days compare as their ratio to it."""
    def rhs(t, y):
        return np.array([y[1], 5.0 * (1 - y[0] ** 2) * y[1] - y[0]])

    _, t = _timed(lambda: solve_ivp(rhs, (0.0, 300.0), [2.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-12), repeats)
    return t["wall_s"]


def engine_chunk_s(config: RunConfig, repeats: int = 3) -> float:
    """Median seconds of one 50-sample chunk with sensitivities, one thread: the machine check of the
    records before 2026-12-15 16:30 (it runs sts-reach's own integrator, so it changes with the code)."""
    _, t = _timed(_one_chunk(config, 50), repeats)
    return t["wall_s"]


def _one_chunk(config: RunConfig, n: int):
    """A callable integrating one chunk of ``n`` fixed samples with sensitivities on one thread."""
    from sts_core import integrate, latin_hypercube

    from .run.tasks import limit_threads

    pr = config.problem
    P = latin_hypercube(pr.box, n, 5)

    def run():
        limit_threads(1)
        try:
            return integrate(pr.closed_loop, P, pr.t_eval, rtol=pr.rtol, atol=pr.atol)
        finally:
            limit_threads(None)

    return run


def user_runs(samples: int, validation_samples: int, workers: int | None, store_dir: str | Path | None = None
              ) -> dict:
    """What a user sees: the wall clock of fresh ``sts-reach run`` processes (store and report), each beside
    the machine check measured just before it: "first" with an empty numba cache (after ``pip install``
    alone: every kernel compiles in the run's workers); "after_compile", the first run after ``sts-reach
    compile`` (what ``make install`` ends with; its seconds in "compile_s"); "warm", the next run; "rerun",
    the warm run again on its finished store and report (:mod:`workflow.run.finished`)."""
    import subprocess
    import sys

    out: dict = {}
    with tempfile.TemporaryDirectory(dir=store_dir) as tmp:
        for name, cache, store in (("first", "empty", "first"), ("after_compile", "installed", "after_compile"),
                                   ("warm", "installed", "warm"), ("rerun", "installed", "warm")):
            env = {**os.environ, "NUMBA_CACHE_DIR": f"{tmp}/numba-cache-{cache}"}
            if name == "after_compile":
                start = time.perf_counter()
                subprocess.run([sys.executable, "-m", "workflow.cli", "compile"], env=env, capture_output=True,
                               check=True, cwd=tmp)
                out["compile_s"] = round(time.perf_counter() - start, 2)
            check = machine_check()
            cmd = [sys.executable, "-m", "workflow.cli", "run", "--store", f"{tmp}/{store}.zarr", "--out",
                   f"{tmp}/{store}-report", "--samples", str(samples), "--validation-samples", str(validation_samples)]
            cmd += ["--workers", str(workers)] if workers else []
            start = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
            wall = time.perf_counter() - start
            row = {"wall_s": round(wall, 2), "machine_check_s": check, "wall_over_machine_check": round(wall / check, 1),
                   "exit_status": proc.returncode}
            try:
                row["phases_s"] = json.loads(proc.stdout)["timings_s"]
            except (ValueError, KeyError):
                row["stderr_tail"] = proc.stderr[-2000:]
            out[name] = row
    return out


def run_bench(samples: int = 500, workers: int | None = None, baseline_samples: int = 2,
              pipeline: bool = True, validation_samples: int | None = None, accuracy_samples: int = 8,
              store_dir: str | Path | None = None, user_run: bool = True) -> dict:
    from sts_core import integrate, latin_hypercube

    n_val = samples if validation_samples is None else validation_samples
    config = RunConfig.from_dict({"sampling": {"samples": samples, "validation_samples": n_val}})
    out: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                             "processor": platform.processor() or platform.machine()},
                 "samples": samples, "validation_samples": n_val, "stages": {}}

    pr = config.problem
    _, t = _timed(lambda: pr.closed_loop)
    out["stages"]["reference and LQR"] = t
    # In-process stages hold every S_x in memory: capped at 500 samples; the pipeline streams any count.
    n_inproc = min(samples, 500)
    out["in_process_samples"] = n_inproc
    P = latin_hypercube(pr.box, n_inproc, 2018)
    for sensitivities in (True, False):  # the kernels of the timed calls (threaded for a batch this size) loaded first
        integrate(pr.closed_loop, P, pr.t_eval[:3], sensitivities=sensitivities)
    sol, t = _timed(lambda: integrate(pr.closed_loop, P, pr.t_eval, rtol=pr.rtol, atol=pr.atol))
    t.update({"samples_per_s": round(n_inproc / t["wall_s"], 1), "steps": sol.n_steps,
              "rejected_steps": sol.n_rejected, "rhs_evaluations_per_sample": sol.n_rhs})
    out["stages"]["sensitivity integration (in-process, all cores)"] = t
    del sol
    _, t = _timed(lambda: integrate(pr.closed_loop, P, pr.t_eval, sensitivities=False, rtol=pr.rtol, atol=pr.atol))
    out["stages"]["simulation without sensitivities (in-process)"] = t
    out["profile_of_one_sample_chunk"] = profile_chunk(config)
    out["machine_check_s"] = {"start": machine_check(), "what": MACHINE_CHECK}
    out["engine_chunk_s"] = engine_chunk_s(config)

    base = scipy_baseline(config, baseline_samples)
    per_sample = out["stages"]["sensitivity integration (in-process, all cores)"]["wall_s"] / n_inproc
    base["speedup_batched_vs_per_sample"] = round(base["seconds_per_sample"] / per_sample, 1)
    out["baseline_solve_ivp"] = base
    out["peak_rss_MiB_before_pipeline"] = _peak_rss_mib()["this_process"]

    if accuracy_samples:
        from .accuracy import accuracy_check

        out["accuracy"] = accuracy_check(config, accuracy_samples)

    if pipeline:
        from distributed import Client

        from .run.executors import DaskExecutor, local_cluster
        from .run.pipeline import run_analysis
        from .report.report import run_report

        n_workers = workers or os.cpu_count() or 1
        with tempfile.TemporaryDirectory(dir=store_dir) as tmp, \
                local_cluster(n_workers) as cluster, \
                Client(cluster) as client, _RSSPoller() as rss:
            start = time.perf_counter()
            record = run_analysis(config, Path(tmp) / "bench.zarr", DaskExecutor(client, show_progress=False),
                                  log=lambda m: None)
            analysis = time.perf_counter() - start
            start = time.perf_counter()
            run_report(Path(tmp) / "bench.zarr", Path(tmp) / "report")
            report = time.perf_counter() - start
            size = sum(f.stat().st_size for f in (Path(tmp) / "bench.zarr").rglob("*") if f.is_file())
            worker_rss = sorted(round(v, 1) for v in client.run(_own_peak_rss_mib).values())
        out["pipeline"] = {"workers": n_workers, "phases_s": record.timings, "report_s": round(report, 3),
                           "tasks": task_statistics(record.task_summaries),
                           "total_s": round(analysis + report, 3), "store_MiB": round(size / 2**20, 1),
                           "peak_rss_MiB": {"client_during_pipeline": round(rss.peak / 2**20, 1),
                                            "workers": worker_rss},
                           "vertices": record.vertices, "falsification": record.falsification}
        out["pipeline"]["ratio_to_paper_5.9h"] = round(5.9 * 3600 / out["pipeline"]["total_s"], 1)
    if user_run:
        out["user_run"] = user_runs(samples, n_val, workers, store_dir)
    out["machine_check_s"]["end"] = machine_check()
    out["machine_check_s"]["end_over_start"] = round(out["machine_check_s"]["end"] / out["machine_check_s"]["start"], 2)
    out["peak_rss_MiB"] = _peak_rss_mib()
    return out
