#!/usr/bin/env bash
# A scheduler and N workers as plain processes on this machine (127.0.0.1 only), then the analysis.
set -euo pipefail
N=${N:-2}
PORT=${PORT:-8786}
STORE=${STORE:-sts-reach.zarr}
dask scheduler --host 127.0.0.1 --port "$PORT" --dashboard-address 127.0.0.1:0 & sched=$!
trap 'kill $sched ${workers[@]:-} 2>/dev/null || true' EXIT
sleep 3
workers=()
for _ in $(seq "$N"); do
  NUMBA_NUM_THREADS=1 dask worker "tcp://127.0.0.1:$PORT" --nthreads 1 --host 127.0.0.1 & workers+=($!)
done
sts-reach run --scheduler "tcp://127.0.0.1:$PORT" --store "$STORE" "$@"
