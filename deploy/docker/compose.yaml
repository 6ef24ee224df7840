# docker compose -f deploy/docker/compose.yaml up --scale worker=4
# Build context is the repository root. The store lives on the shared volume `store`, mounted at the
# same path (/data) in every container. Ports are published on 127.0.0.1 only.
services:
  scheduler:
    build: {context: ../.., dockerfile: deploy/docker/Dockerfile}
    image: sts-reach:latest
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports: ["127.0.0.1:8787:8787"]
  worker:
    image: sts-reach:latest
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1"]
    depends_on: [scheduler]
    volumes: ["store:/data"]
    deploy: {replicas: 2}
  client:
    image: sts-reach:latest
    command: ["sts-reach", "run", "--scheduler", "tcp://scheduler:8786", "--store", "/data/sts-reach.zarr", "--out", "/data/report"]
    depends_on: [scheduler, worker]
    volumes: ["store:/data"]
volumes:
  store: {}
