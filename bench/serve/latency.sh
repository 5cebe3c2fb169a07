#!/usr/bin/env bash
# Round-trip latency of `trainer serve` through openpi-client on loopback, beside its PyTorch
# peer, in one command: `bash bench/serve/latency.sh`.
#
# Fits, once per run, on generated MetaWorld-shaped data (39-D float64 states, T = 8 chunks,
# the cpu preset's trunk 512 and branches 256 / 128):
#   bench    the benchmark head: `xyz g`, 32x32x16 translation grid;
#   libero   the LIBERO-shaped head: `xyz rpy g`, 48x48x24 translation and 24^3 rotation grids;
#   l1       an L1 head on the benchmark data (the regression baseline, Rust only).
# Serves each with `trainer serve`, and bench and libero also with bench/serve/torch_server.py
# (the PyTorch peer: `trainer export`'s state_dict in a torch.nn.Module, openpi's protocol over
# websockets + msgpack, torch pinned by bench/requirements-torch.txt in target/torch-venv),
# then runs bench/serve/latency.py over all of them in alternating rounds with 1 and 4 clients.
# Exits non-zero if a target is missed: the benchmark head's 1-client round trip p50 <= 1.5 ms,
# and the LIBERO-shaped head >= 2x faster than its PyTorch peer (p50, 1 and 4 clients).
# About 5 minutes once built and installed (the first run builds in release and installs both
# venvs, torch's ~7 GB among them).
# Environment: LATENCY_REQUESTS (per server and client count, default 1000), LATENCY_ROUNDS
# (default 5), LATENCY_SECONDS (cap per round and server, default 30), TORCH_THREADS (the
# peer's intra-op threads, default torch's own: one per core), and bench/serve/env.sh's.
set -euo pipefail
# shellcheck source=bench/serve/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
# shellcheck source=bench/torch_env.sh
source "$root/bench/torch_env.sh"

serve_setup
torch_setup
echo "== fitting the benchmark heads" >&2
fit=(--steps 100 --batch 32)
serve_head "$work/latency-bench.amap" "${fit[@]}" --trans-grid 32x32x16
serve_head "$work/latency-libero.amap" --layout "xyz rpy g" "${fit[@]}" \
    --trans-grid 48x48x24 --rot-grid 24x24x24
serve_head "$work/latency-l1.amap" --head l1 "${fit[@]}"

pids=()
targets=()
cleanup() {
    for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
for name in bench libero l1; do
    serve_start "$work/latency-$name.amap" --obs-key state
    pids+=("$SERVE_PID")
    targets+=("$name=$SERVE_PORT")
done
SERVE_PID=""

# The PyTorch peers, on the same exported weights.
torch_start() {
    local head="$1" log state
    state="${head%.amap}.torch.safetensors"
    log="${head%.amap}.torch.log"
    "$trainer" export "$head" --format torch -o "$state" >/dev/null
    : >"$log"
    threads=()
    if [ -n "${TORCH_THREADS:-}" ]; then threads=(--threads "$TORCH_THREADS"); fi
    "$torch_py" "$root/bench/serve/torch_server.py" "$state" --obs-key state \
        ${threads[@]+"${threads[@]}"} 2>"$log" &
    pids+=("$!")
    wait_listening "$!" "$log" "PyTorch peer for $head"
    TORCH_PORT="$LISTEN_PORT"
}
for name in bench libero; do
    torch_start "$work/latency-$name.amap"
    targets+=("$name-torch=$TORCH_PORT")
done

echo "== measuring (load average $(cut -d' ' -f1-3 /proc/loadavg))" >&2
status=0
"$py" "$root/bench/serve/latency.py" --obs-key state \
    --requests "${LATENCY_REQUESTS:-1000}" --rounds "${LATENCY_ROUNDS:-5}" \
    --seconds "${LATENCY_SECONDS:-30}" --clients 1,4 \
    --check-p50 bench=1.5 --check-ratio bench/bench-torch=0 --check-ratio libero/libero-torch=2 \
    "${targets[@]}" || status=1
for p in "${pids[@]}"; do
    SERVE_PID="$p"
    serve_stop || status=1
done
pids=()
exit "$status"
