"""The deploy recipes, validated as far as this machine can (no Docker engine, no SLURM, no Kubernetes)."""

import subprocess
import sys
from pathlib import Path

import yaml

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def test_compose_file_has_scheduler_workers_and_a_shared_store():
    compose = yaml.safe_load((DEPLOY / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"scheduler", "worker", "client"} <= set(services)
    assert services["scheduler"]["command"][:2] == ["dask", "scheduler"]
    assert services["worker"]["command"][:3] == ["dask", "worker", "tcp://scheduler:8786"]
    assert "--scheduler" in services["client"]["command"]
    # one volume, mounted at the same path where workers and client see the store
    assert services["worker"]["volumes"] == services["client"]["volumes"] == ["store:/data"]
    store = services["client"]["command"][services["client"]["command"].index("--store") + 1]
    assert store.startswith("/data/")
    # published ports stay on loopback
    for svc in services.values():
        for port in svc.get("ports", []):
            assert port.startswith("127.0.0.1:")
    assert "store" in compose["volumes"]


def test_dockerfile_installs_the_package():
    text = (DEPLOY / "docker" / "Dockerfile").read_text()
    assert text.startswith("# ") and "FROM python:3.11" in text and "pip install ." in text
    for part in ("sts_core", "storage", "workflow", "pyproject.toml"):
        assert part in text


def test_kubernetes_manifest_is_a_daskcluster_the_operator_accepts():
    manifest = yaml.safe_load((DEPLOY / "kubernetes" / "daskcluster.yaml").read_text())
    assert manifest["apiVersion"] == "kubernetes.dask.org/v1" and manifest["kind"] == "DaskCluster"
    spec = manifest["spec"]
    worker, scheduler = spec["worker"], spec["scheduler"]
    assert worker["replicas"] >= 1
    w = worker["spec"]["containers"][0]
    assert w["args"][:2] == ["dask", "worker"] and "--nthreads" in w["args"]
    assert any(v["persistentVolumeClaim"]["claimName"] for v in worker["spec"]["volumes"])
    s = scheduler["spec"]["containers"][0]
    assert s["args"][:2] == ["dask", "scheduler"]
    ports = {p["name"]: p["containerPort"] for p in s["ports"]}
    assert ports == {"tcp-comm": 8786, "http-dashboard": 8787}
    service = scheduler["service"]
    assert service["type"] == "ClusterIP"  # not exposed outside the cluster
    assert service["selector"] == {"dask.org/cluster-name": manifest["metadata"]["name"], "dask.org/component": "scheduler"}


def test_slurm_recipe_builds_its_job_script():
    sys.path.insert(0, str(DEPLOY / "slurm"))
    try:
        import cluster
    finally:
        sys.path.pop(0)
    c = cluster.make_cluster(jobs=0, queue="normal", account="proj", walltime="00:30:00", interface=None)
    try:
        script = c.job_script()
    finally:
        c.close()
    assert "#SBATCH" in script and "-p normal" in script and "-A proj" in script and "-t 00:30:00" in script
    assert "export NUMBA_NUM_THREADS=1" in script
    assert "distributed.cli.dask_worker" in script or "dask worker" in script


def test_process_recipes_use_current_commands_and_loopback():
    for name in ("start-local.sh", "start-tls.sh"):
        text = (DEPLOY / "processes" / name).read_text()
        assert "dask scheduler" in text and "dask worker" in text
        assert "dask-scheduler" not in text and "dask-worker" not in text
        assert "127.0.0.1" in text
        subprocess.run(["bash", "-n", str(DEPLOY / "processes" / name)], check=True)
    assert "require-encryption: true" in (DEPLOY / "README.md").read_text()
    assert "runs whatever its clients send" in (DEPLOY / "README.md").read_text()
