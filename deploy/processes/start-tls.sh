#!/usr/bin/env bash
# As start-local.sh, with TLS between scheduler, workers and client (certificates as in ../README.md).
set -euo pipefail
CERTS=${CERTS:-./certs}
export DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION=True
export DASK_DISTRIBUTED__COMM__TLS__CA_FILE="$CERTS/ca.pem"
export DASK_DISTRIBUTED__COMM__TLS__SCHEDULER__CERT="$CERTS/scheduler.pem"
export DASK_DISTRIBUTED__COMM__TLS__SCHEDULER__KEY="$CERTS/scheduler.key"
export DASK_DISTRIBUTED__COMM__TLS__WORKER__CERT="$CERTS/worker.pem"
export DASK_DISTRIBUTED__COMM__TLS__WORKER__KEY="$CERTS/worker.key"
export DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT="$CERTS/client.pem"
export DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY="$CERTS/client.key"
dask scheduler --protocol tls --host 127.0.0.1 --port 8786 --dashboard-address 127.0.0.1:0 & sched=$!
trap 'kill $sched ${workers[@]:-} 2>/dev/null || true' EXIT
sleep 3
workers=()
for _ in $(seq "${N:-2}"); do
  NUMBA_NUM_THREADS=1 dask worker tls://127.0.0.1:8786 --nthreads 1 --host 127.0.0.1 & workers+=($!)
done
sts-reach run --scheduler tls://127.0.0.1:8786 "$@"
