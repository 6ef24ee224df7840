"""sts-reach on SLURM with dask-jobqueue: workers as batch jobs, the analysis from the login node."""

from __future__ import annotations

import argparse


def make_cluster(jobs: int, queue: str | None, account: str | None, walltime: str, interface: str | None):
    from dask_jobqueue import SLURMCluster

    cluster = SLURMCluster(
        cores=1, processes=1, memory="4GiB", walltime=walltime, queue=queue, account=account,
        interface=interface, job_script_prologue=["export NUMBA_NUM_THREADS=1"],
    )
    cluster.scale(jobs=jobs)
    return cluster


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--jobs", type=int, default=4)
    parser.add_argument("--queue")
    parser.add_argument("--account")
    parser.add_argument("--walltime", default="01:00:00")
    parser.add_argument("--interface", help="network interface of the cluster network, e.g. ib0")
    parser.add_argument("--store", required=True, help="store path on the shared file system")
    parser.add_argument("--print-job-script", action="store_true")
    args = parser.parse_args(argv)
    cluster = make_cluster(args.jobs, args.queue, args.account, args.walltime, args.interface)
    if args.print_job_script:
        print(cluster.job_script())
        return 0
    from workflow.cli import main as sts_reach

    return sts_reach(["run", "--scheduler", cluster.scheduler_address, "--store", args.store])


if __name__ == "__main__":
    raise SystemExit(main())
