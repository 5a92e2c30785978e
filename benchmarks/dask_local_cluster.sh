#!/usr/bin/env bash
# A real Dask cluster on this machine: one `dask scheduler` and two `dask worker` processes on loopback,
# a closed-loop study (or, with FLIPNLP_COMMAND=sweep, a sweep) run through it with --dask, then both
# stopped (also on Ctrl-C or an error).
#
#   bash benchmarks/dask_local_cluster.sh [OUT] [RUNS] [extra flipnlp closed-loop flags...]
#   FLIPNLP_COMMAND=sweep bash benchmarks/dask_local_cluster.sh OUT DISPERSIONS [extra flipnlp sweep flags...]
#
# OUT (default runs/cl-dask) receives the study; RUNS (default 20) its draws (a sweep: its dispersions per
# C_D). The same study on the local pool (`--workers 2`) gives the same rows (tests/test_sweep.py,
# tests/test_closedloop.py); docs/cluster.md says how to run it on a real cluster.
set -euo pipefail
out=${1:-runs/cl-dask}
runs=${2:-20}
command=${FLIPNLP_COMMAND:-closed-loop}
case "$command" in
    closed-loop) count=--runs ;;
    sweep) count=--dispersions ;;
    *) echo "FLIPNLP_COMMAND: expected closed-loop or sweep, got $command" >&2; exit 2 ;;
esac
shift $(( $# > 2 ? 2 : $# ))
port=${DASK_PORT:-8786}
logs=$(mktemp -d)
pids=()
stop() {
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
    echo "scheduler and workers stopped (logs: $logs)"
}
trap stop EXIT
dask scheduler --host 127.0.0.1 --port "$port" --no-dashboard >"$logs/scheduler.log" 2>&1 &
pids+=($!)
for i in 1 2; do  # one thread per worker: each flight is one process's work, like the local pool
    dask worker "tcp://127.0.0.1:$port" --nthreads 1 --nworkers 1 --no-dashboard --name "w$i" \
        >"$logs/worker$i.log" 2>&1 &
    pids+=($!)
done
python - "$port" <<'EOF'  # wait until both workers have joined (at most a minute)
import sys, time
from dask.distributed import Client
with Client(f"tcp://127.0.0.1:{sys.argv[1]}", timeout=60) as client:
    client.wait_for_workers(2, timeout=60)
    print(f"cluster up: {len(client.scheduler_info()['workers'])} workers at {client.scheduler.address}")
EOF
time flipnlp "$command" --case 1 "$count" "$runs" --dask "tcp://127.0.0.1:$port" --out "$out" --no-progress "$@"
