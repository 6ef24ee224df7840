"""The ``sts-reach`` command line: run, status, report, compare, tune, compile, bench."""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from pathlib import Path

DEFAULT_STORE = "sts-reach.zarr"
EXIT_NOT_CONFIRMED = 4
EXIT_NO_DESIGN = 5
EXIT_VIOLATED = 6
EXIT_UNDECIDED = 7
SCHEDULER_TIMEOUT_S = 10  # from the command's start to "cannot reach the Dask scheduler"
_STARTED = time.monotonic()
EXIT_STATUS = """exit status:
  0  done (run: and, if the refinement ran, no known trajectory leaves the final bounds)
  1  status: the store is incomplete
  2  bad input: configuration, option, path, or a scheduler that does not answer (the message names it)
  3  the store cannot be used (another configuration, schema version, a live run holds it, or its root
     metadata is damaged)
  4  run: the refinement budget ran out with known trajectories outside the bounds (not confirmed), and no
     requirement is violated
  5  compare: no design of the pool could be analysed; tune: no searched design could be confirmed (each
     one's reason is in the output)
  6  run: a requirement is violated (its counterexample is in the store's requirements group and the report)
  7  run: a requirement is undecided (the bounds cross its limit, no trajectory found does), none is violated
     and the bounds are confirmed
  4, 6 and 7 are answers of a finished analysis, not failures of the command"""


class Refused(Exception):
    """An input mistake (an option, a path, an address): one line on stderr, exit status 2."""


# The smallest value of each count option, per command (an impossible count is refused naming it).
COUNT_MINIMUM = {"run": {"workers": 1, "samples": 1, "validation_samples": 0},
                 "compare": {"workers": 1, "samples": 1, "validation_samples": 0},
                 "tune": {"workers": 1, "designs": 1},
                 "bench": {"workers": 1, "samples": 1, "validation_samples": 0, "accuracy_samples": 0}}


def check_counts(args) -> None:
    for name, minimum in COUNT_MINIMUM.get(args.command, {}).items():
        value = getattr(args, name, None)
        if value is not None and value < minimum:
            raise Refused(f"--{name.replace('_', '-')} must be {'positive' if minimum else 'non-negative'}, got {value}")


def _folder_problem(folder: Path, named: bool = False) -> str | None:
    """Why nothing can be written in ``folder`` (a phrase naming it, unless ``named``: the option's own
    path, already named), or None."""
    it = "it" if named else str(folder)
    if not folder.exists():
        return "no such folder" if named else f"the folder {folder} does not exist"
    if not folder.is_dir():
        return "not a folder" if named else f"{folder} is not a folder"
    try:
        import tempfile

        tempfile.TemporaryFile(dir=folder).close()  # O_TMPFILE where it can: leaves no name behind
    except OSError as exc:
        return f"cannot write in {it} ({exc.strerror or exc})"
    return None


def check_output_folder(option: str, path: str | Path, existing_file_ok: bool = False) -> None:
    """A folder this command will write into, or create in its (existing, writable) parent folder."""
    path = Path(path)
    if path.is_dir():
        problem = _folder_problem(path, named=True)
    elif path.exists():
        problem = None if existing_file_ok else "exists and is not a folder"
    else:
        problem = _folder_problem(path.parent)
    if problem:
        raise Refused(f"{option} {path}: {problem}")


def connect(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A Client of the scheduler at ``address``, or Refused ``timeout`` seconds after the command
    started (but never less than 3 s of trying; a refused TCP connection or an unknown host at once)."""
    from distributed import Client
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location)
    except ValueError as exc:
        raise Refused(f"--scheduler {address}: not a scheduler address ({exc}); e.g. tcp://host:8786") from None
    deadline = max(_STARTED + timeout, time.monotonic() + 3.0)
    failed = f"cannot reach the Dask scheduler at {address} within {timeout:g} s"
    if scheme == "tcp":  # a closed port or an unknown host fails now, not after the timeout
        try:
            socket.create_connection((host, port), timeout=deadline - time.monotonic()).close()
        except socket.timeout:
            raise Refused(f"{failed} (no answer)") from None
        except socket.gaierror as exc:
            raise Refused(f"{failed} (unknown host {host}: {exc.strerror})") from None
        except OSError as exc:
            raise Refused(f"{failed} ({(exc.strerror or str(exc)).lower()})") from None
    try:
        # distributed's handshake has no time limit of its own (a port that accepts and never answers
        # would hang Client() for ever): one handshake under a deadline first, then the Client
        _handshake(address, max(deadline - time.monotonic(), 1.0))
        return Client(address, timeout=timeout)  # it has just answered
    except ValueError as exc:
        raise Refused(f"--scheduler {address}: not a scheduler address ({exc}); e.g. tcp://host:8786") from None
    except (OSError, TimeoutError):
        raise Refused(f"{failed} (no Dask scheduler answered there)") from None


def _handshake(address: str, timeout: float) -> None:
    import asyncio

    from distributed.comm import connect as dask_connect

    async def handshake():
        comm = await asyncio.wait_for(dask_connect(address, timeout=timeout), timeout)
        await comm.close()

    asyncio.run(handshake())


def _executor(args):
    """A local cluster sized to the machine (or --workers; :func:`~workflow.run.executors.local_cluster`), or
    --scheduler ADDRESS."""
    from distributed import Client

    from .run.executors import DaskExecutor, local_cluster

    if args.scheduler:
        client = connect(args.scheduler)
        cluster = None
    else:
        cluster = local_cluster(args.workers or os.cpu_count() or 1, dashboard=True)
        client = Client(cluster)
    print(f"dask: {len(client.scheduler_info()['workers'])} worker(s) at {client.scheduler.address}; "
          f"dashboard {client.dashboard_link}", file=sys.stderr)
    return DaskExecutor(client), client, cluster


def _start_workers_early(args, drawing: bool) -> None:
    """For a local cluster: its workers' imports begin now (:func:`~workflow.run.executors.start_worker_server`)."""
    if not (args.serial or args.scheduler):
        from .run.executors import start_worker_server

        start_worker_server(drawing=drawing)


def cmd_run(args) -> int:
    overrides = {"sampling.samples": args.samples, "sampling.validation_samples": args.validation_samples,
                 "problem.model": _model_path(args)}
    from .run.finished import may_be_finished

    if not args.verify and may_be_finished(args.store, None if args.no_report else args.out) \
            and _answered_from_store(args, overrides):
        return verdict_status(args.store)
    _start_workers_early(args, drawing=not args.no_report)  # the report's figures are drawn on the workers
    from .config import ConfigError, RunConfig
    from .run.pipeline import run_analysis

    try:
        config = RunConfig.from_file(args.config, **overrides)
    except ConfigError as exc:
        return _mistakes("sts-reach: configuration error", exc)
    _check_outputs(args)

    def work(executor, quiet):
        record = run_analysis(config, args.store, executor, log=_say, verify=args.verify)
        processes: dict[str, int] = {}  # pid → integration tasks it ran (which processes did the work)
        for summary in record.task_summaries:
            processes[str(summary["pid"])] = processes.get(str(summary["pid"]), 0) + 1
        print(json.dumps({"store": str(args.store), "timings_s": record.timings, "vertices": record.vertices,
                          "failed_samples": record.failed_samples,
                          "computed_chunks": {g: len(c) for g, c in record.computed_chunks.items()},
                          "repaired_chunks": record.repaired_chunks, "removed_groups": record.removed_groups,
                          "integration_processes": processes}, indent=2),
              flush=True)
        # the report while the cluster is up: its workers draw the figures
        return 0 if args.no_report else cmd_report(argparse.Namespace(store=args.store, out=args.out, config=config,
                                                                       executor=executor, stamp=True))

    rc = _on_cluster(args, work)
    if rc:
        return rc
    return verdict_status(args.store)


def _answered_from_store(args, overrides: dict) -> bool:
    """A finished store's rerun (:mod:`workflow.run.finished`): when the store holds every group this configuration
    asks, undamaged, and --out its report as drawn for it, the run's record and lines come from the store, with no
    cluster, no reference and no drawing. Anything else (or anything unreadable) is the full run's to find."""
    from .config import RunConfig
    from .run.finished import report_current, store_finished

    try:
        config = RunConfig.from_file(args.config, describe=False, **overrides)
        if not (store_finished(config, args.store) and (args.no_report or report_current(config, args.store, args.out))):
            return False
        from storage.store import store_attrs

        from .config import sample_groups

        bounds = store_attrs(Path(args.store) / "bounds")
    except Exception:  # noqa: BLE001 -- a probe that only reads: the full run meets the same and says what it is
        return False
    groups = sample_groups(config)
    _say(f"run: {args.store} holds every group of this configuration, undamaged"
         + ("" if args.no_report else f", and {args.out} its report") + "; nothing to compute or draw "
         "(--verify reads every chunk back)")
    print(json.dumps({"store": str(args.store), "timings_s": {}, "vertices": json.loads(bounds.get("vertices", "{}")),
                      "failed_samples": bounds.get("failed_samples", 0), "computed_chunks": {g: 0 for g in groups},
                      "repaired_chunks": {}, "removed_groups": {}, "integration_processes": {}}, indent=2), flush=True)
    return True


def verdict_status(store) -> int:
    """The run's verdicts on stderr, a line each, and its exit status: 6 a requirement violated, else 4 the bounds
    not confirmed, else 7 a requirement undecided, else 0."""
    from .report.summary import refinement_verdict, requirements_verdict

    confirmed, line = refinement_verdict(store)
    print(f"sts-reach: {line}", file=sys.stderr)
    counts, line = requirements_verdict(store)
    if line:
        print(f"sts-reach: {line}", file=sys.stderr)
    if counts.get("violated"):
        return EXIT_VIOLATED
    if confirmed is False:
        return EXIT_NOT_CONFIRMED
    return EXIT_UNDECIDED if counts.get("undecided") else 0


def _check_outputs(args) -> None:
    """--store and (unless --no-report) --out can be written, before any work (a file as --store: the store
    refuses it, exit 3)."""
    check_output_folder("--store", args.store, existing_file_ok=True)
    if not args.no_report:
        check_output_folder("--out", args.out)


def _model_path(args) -> str | None:
    """--model FILE, relative to the working folder (a model file named in --config is relative to that file)."""
    return str(Path(args.model).resolve()) if getattr(args, "model", None) else None


def _say(message: str) -> None:
    from .run.executors import log_line

    log_line(message)


def _on_cluster(args, work):
    """``work(executor, quiet_executor)`` on the local cluster, --scheduler or --serial, the cluster closed
    after; exit status 3 (said in one line) when the store cannot be used."""
    from storage.lock import StoreLocked
    from storage.store import StoreError

    from .run.executors import DaskExecutor

    executor, client, cluster = _executor(args) if not args.serial else (_serial(), None, None)
    try:
        return work(executor, DaskExecutor(client, show_progress=False) if client is not None else None)
    except (StoreError, StoreLocked) as exc:
        print(f"sts-reach: {exc}", file=sys.stderr)
        return 3
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _serial():
    from .run.executors import SerialExecutor

    return SerialExecutor()


def cmd_status(args) -> int:
    from storage.store import StoreDamaged, StoreError

    from .status import store_status

    try:
        status = store_status(args.store, verify=args.verify)
    except StoreDamaged as exc:
        print(f"sts-reach: {exc}", file=sys.stderr)
        return 3
    except (FileNotFoundError, StoreError) as exc:
        print(f"sts-reach: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(status, indent=2))
    return 0 if status["complete"] else 1


def cmd_report(args) -> int:
    from storage.store import StoreError

    from .api import report_from_store

    from .config import ConfigError

    check_output_folder("--out", args.out)
    try:
        files = report_from_store(args.store, Path(args.out), config=getattr(args, "config", None),
                                  executor=getattr(args, "executor", None))
    except (FileNotFoundError, ConfigError) as exc:  # ConfigError: a store of a system not registered here
        print(f"sts-reach: {exc}", file=sys.stderr)
        return 2
    except StoreError as exc:  # damaged, or a run holds it
        print(f"sts-reach: {exc}", file=sys.stderr)
        return 3
    if getattr(args, "stamp", False):  # a run's report: the next run of the same finished store draws nothing
        from .run.finished import stamp_report

        stamp_report(args.config, args.store, args.out, files)
    print(f"report: {len(files)} files in {args.out}", file=sys.stderr)
    return 0


def cmd_compile(args) -> int:
    from .config import ConfigError, RunConfig
    from .run.tasks import compile_kernels

    start = time.perf_counter()
    try:
        config = RunConfig.from_file(args.config, **{"problem.model": _model_path(args)})  # builds the system
    except ConfigError as exc:
        return _mistakes("sts-reach: configuration error", exc)
    import numba

    seconds = {"configuration": round(time.perf_counter() - start, 3), **compile_kernels(config)}
    print(json.dumps({"system": config.description.name, "seconds": seconds,
                      "numba_cache_dir": numba.config.CACHE_DIR or "next to the package's sources"}, indent=2))
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench
    from .config import ConfigError

    if args.accuracy_samples == 1:
        raise Refused("--accuracy-samples must be 0 (skip) or at least 2: the bounds of one sample have no width")
    if args.store_dir is not None:
        problem = _folder_problem(Path(args.store_dir), named=True)
        if problem:
            raise Refused(f"--store-dir {args.store_dir}: {problem}")
    try:
        result = run_bench(samples=args.samples, workers=args.workers, validation_samples=args.validation_samples,
                           accuracy_samples=args.accuracy_samples, store_dir=args.store_dir,
                           user_run=not args.no_user_run)
    except ConfigError as exc:
        return _mistakes("sts-reach bench: configuration error", exc)
    print(json.dumps(result, indent=2))
    return 0


def _mistakes(prefix: str, exc: Exception) -> int:
    """A bad input's mistakes, one line each behind ``prefix``, before any work: exit 2."""
    print("\n".join(f"{prefix}: {line}" for line in str(exc).splitlines()), file=sys.stderr)
    return 2


def _refused(command: str, kind: str, exc: Exception) -> int:
    """A bad input file's mistakes, one line each, before any work: exit 2."""
    return _mistakes(f"sts-reach {command}: {kind} error", exc)


def cmd_compare(args) -> int:
    from .config import ConfigError, RunConfig
    from .design.pool import PoolError, load_pool

    try:
        base = RunConfig.from_file(args.config) if args.config else None
        pool = load_pool(args.pool, base, {"sampling.samples": args.samples,
                                           "sampling.validation_samples": args.validation_samples})
    except PoolError as exc:
        return _refused("compare", "pool", exc)
    except ConfigError as exc:
        return _refused("compare", "configuration", exc)
    _check_outputs(args)
    _start_workers_early(args, drawing=False)  # only once the input is known to be good
    from .design.compare import run_comparison  # the analysis's modules: only for a pool that is good

    record = _on_cluster(args, lambda executor, quiet: run_comparison(pool, args.store, executor, log=_say,
                                                                     quiet_executor=quiet))
    if isinstance(record, int):
        return record
    print(json.dumps({"store": str(args.store), "timings_s": record.timings, "designs": record.designs}, indent=2))
    if not args.no_report:
        from .design.compare_report import comparison_report

        files = comparison_report(args.store, Path(args.out))
        print(f"report: {len(files)} files in {args.out}", file=sys.stderr)
    failed = [n for n, d in record.designs.items() if d["status"] != "analysed"]
    print(f"sts-reach compare: {len(record.designs) - len(failed)} of {len(record.designs)} designs analysed"
          + (f"; failed: {', '.join(failed)}" if failed else ""), file=sys.stderr)
    return EXIT_NO_DESIGN if len(failed) == len(record.designs) else 0


def cmd_tune(args) -> int:
    from .config import ConfigError, RunConfig
    from .design.pool import PoolError
    from .design.tune import check_search, load_search, resolve_search, run_tune

    try:
        base = RunConfig.from_file(args.config) if args.config else None
        search = load_search(args.search)
        if args.designs is not None:
            from dataclasses import replace

            search = replace(search, designs=args.designs)
        search = resolve_search(search, base)
        check_search(search, base)  # every design of the screen, as the search will make them
    except PoolError as exc:
        return _refused("tune", "search", exc)
    except ConfigError as exc:
        return _refused("tune", "configuration", exc)
    _check_outputs(args)
    _start_workers_early(args, drawing=False)  # only once the input is known to be good

    def work(executor, quiet):
        try:
            return run_tune(search, args.store, executor, log=_say, quiet_executor=quiet, base=base)
        except PoolError as exc:  # a design of the search that the system refuses: its key named
            return _refused("tune", "search", exc)

    record = _on_cluster(args, work)
    if isinstance(record, int):
        return record
    print(json.dumps({"store": str(args.store), "stages": {k: {kk: v[kk] for kk in ("seconds", "failed")}
                                                            | {"designs": len(v["designs"])}
                                                            for k, v in record.stages.items()},
                      "confirm": {"designs": len(record.confirm.designs), "timings_s": record.confirm.timings,
                                  "failed": {n: d["reason"] for n, d in record.confirm.designs.items()
                                             if d["status"] != "analysed"}},
                      "finalists": record.finalists}, indent=2))
    if not args.no_report:
        from .design.tune_report import tune_report

        files = tune_report(args.store, Path(args.out))
        print(f"report: {len(files)} files in {args.out}", file=sys.stderr)
    screened = next(iter(record.stages.values()))
    confirmed = [n for n in record.finalists if record.confirm.designs[n]["status"] == "analysed"]
    print(f"sts-reach tune: {len(screened['designs']) - len(record.references)} designs screened ({len(screened['failed'])} failed), "
          f"{len(confirmed)} of {len(record.finalists)} finalists analysed in full"
          + (f"; best: {record.best}" if confirmed else ""), file=sys.stderr)
    return 0 if confirmed else EXIT_NO_DESIGN


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sts-reach", description=__doc__, epilog=EXIT_STATUS,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    common = dict(epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)

    run = sub.add_parser("run", **common, help="the paper's analysis (or --config FILE) into a store; resumes")
    run.add_argument("--config", help="TOML configuration (defaults: the paper's)")
    run.add_argument("--model", help="a model file (a Python module of equations: states, parameters, inputs, "
                     "outputs, x0, time, control, dynamics, output): the system to analyse")
    run.add_argument("--store", default=DEFAULT_STORE, help=f"Zarr store path (default ./{DEFAULT_STORE})")
    run.add_argument("--samples", type=int, help="number of P_b samples (sampling.samples)")
    run.add_argument("--validation-samples", type=int, help="number of P_s samples (sampling.validation_samples)")
    where = run.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786 (refused "
                       f"when it does not answer within {SCHEDULER_TIMEOUT_S} s)")
    where.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    where.add_argument("--serial", action="store_true", help="no Dask: every task in this process")
    run.add_argument("--out", default="sts-reach-report", help="report folder (default ./sts-reach-report)")
    run.add_argument("--no-report", action="store_true", help="do not write the report")
    run.add_argument("--verify", action="store_true", help="read every stored chunk and derived group back first, "
                     "and compute again what does not read back (a checksum failing), with what depends on it")
    run.set_defaults(func=cmd_run)

    status = sub.add_parser("status", **common, help="what is done and what is missing in a store")
    status.add_argument("--store", default=DEFAULT_STORE)
    status.add_argument("--verify", action="store_true",
                        help="also read every chunk back (by default only file sizes are checked against the completion record)")
    status.set_defaults(func=cmd_status)

    report = sub.add_parser("report", **common, help="figures (PNG) and summary.json/summary.md from a store")
    report.add_argument("--store", default=DEFAULT_STORE)
    report.add_argument("--out", default="sts-reach-report")
    report.set_defaults(func=cmd_report)

    compare = sub.add_parser("compare", **common,
                             help="a pool of controller designs (--pool FILE; default: the shipped pool) analysed as one "
                                  "batch into one store, and ranked by their worst case; resumes per design")
    compare.add_argument("--pool", help="TOML pool of designs (default: the shipped pool around the paper's LQR)")
    compare.add_argument("--config", help="TOML run configuration every design shares (the pool's [run] applies on top)")
    compare.add_argument("--store", default="sts-reach-compare.zarr", help="Zarr store path (default ./sts-reach-compare.zarr)")
    compare.add_argument("--samples", type=int, help="number of P_b samples of every design (sampling.samples)")
    compare.add_argument("--validation-samples", type=int, help="number of P_s samples (sampling.validation_samples)")
    where = compare.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    where.add_argument("--serial", action="store_true", help="no Dask: every task in this process")
    compare.add_argument("--out", default="sts-reach-compare-report", help="report folder (default ./sts-reach-compare-report)")
    compare.add_argument("--no-report", action="store_true", help="do not write the report")
    compare.set_defaults(func=cmd_compare)

    tune = sub.add_parser("tune", **common,
                          help="a search over the LQR's weights (--search FILE; default: the shipped search): many designs "
                               "screened at few samples, the best promoted and confirmed in full; resumes per design")
    tune.add_argument("--search", help="TOML search (default: log-uniform factors of Q, R, S; workflow/data/search.toml)")
    tune.add_argument("--config", help="TOML run configuration every design shares (the search's [run] applies on top)")
    tune.add_argument("--designs", type=int, help="designs screened (budget.designs)")
    tune.add_argument("--store", default="sts-reach-tune.zarr", help="Zarr store path (default ./sts-reach-tune.zarr)")
    where = tune.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    where.add_argument("--serial", action="store_true", help="no Dask: every task in this process")
    tune.add_argument("--out", default="sts-reach-tune-report", help="report folder (default ./sts-reach-tune-report)")
    tune.add_argument("--no-report", action="store_true", help="do not write the report")
    tune.set_defaults(func=cmd_tune)

    comp = sub.add_parser("compile", **common, help="compile the numba kernels of the configuration into numba's cache "
                          "(make install does it; otherwise the first run's workers compile them, each piece once)")
    comp.add_argument("--config", help="TOML configuration (defaults: the paper's)")
    comp.add_argument("--model", help="a model file: compile its kernels")
    comp.set_defaults(func=cmd_compile)

    bench = sub.add_parser("bench", **common, help="the benchmark, as JSON")
    bench.add_argument("--samples", type=int, default=500, help="P_b samples of the pipeline run (default 500)")
    bench.add_argument("--validation-samples", type=int, default=None, help="P_s samples (default: as many as --samples)")
    bench.add_argument("--workers", type=int, default=None, help="workers of the local cluster (default: one per core)")
    bench.add_argument("--accuracy-samples", type=int, default=8,
                       help="samples of the accuracy check against the independent solve_ivp path (0: skip)")
    bench.add_argument("--store-dir", default=None, help="folder for the temporary store (default: the system's temp)")
    bench.add_argument("--no-user-run", action="store_true",
                       help="skip the two fresh `sts-reach run` processes (first with an empty numba cache, then warm)")
    bench.set_defaults(func=cmd_bench)

    args = parser.parse_args(argv)
    try:
        check_counts(args)
        return args.func(args)
    except Refused as exc:
        print(f"sts-reach {args.command}: {exc}", file=sys.stderr)
        return 2


def console() -> None:
    """The ``sts-reach`` command: :func:`main`, then the process ends at once with its exit status. By then
    the cluster is closed and every file written; the interpreter's teardown would only free memory and
    join idle threads (0.6 s after a run)."""
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    console()
