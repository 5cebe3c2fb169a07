#!/usr/bin/env bash
# Round-trip latency of `trainer serve` through openpi-client on loopback, in one command:
# `bash bench/serve/latency.sh`.
#
# Fits the representative head once per run on generated MetaWorld-shaped data (39-D states,
# T = 8 chunks of `xyz g`, 32x32x16 translation grid, the cpu preset's trunk 512) and an L1 head
# on the same data, serves both on free loopback ports and prints bench/serve/latency.py's table:
# client round trip p50/p99 against the server's own infer_ms (and its arrival-to-send total),
# with one client and with two at once.
# Environment: LATENCY_REQUESTS (per row, default 2000), LATENCY_SECONDS (cap per row, default
# 60), and bench/serve/env.sh's.
set -euo pipefail
# shellcheck source=bench/serve/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

serve_setup
echo "== fitting the benchmark heads" >&2
fit=(--trans-grid 32x32x16 --steps 200 --batch 32)
serve_head "$work/latency-heatmap.amap" "${fit[@]}"
serve_head "$work/latency-l1.amap" --head l1 "${fit[@]}"

pids=()
targets=()
for name in heatmap l1; do
    serve_start "$work/latency-$name.amap" --obs-key state
    pids+=("$SERVE_PID")
    targets+=("$name-32x32x16=$SERVE_PORT")
done
SERVE_PID=""
trap 'for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done' EXIT

echo "== measuring" >&2
status=0
"$py" "$root/bench/serve/latency.py" --obs-key state \
    --requests "${LATENCY_REQUESTS:-2000}" --seconds "${LATENCY_SECONDS:-60}" "${targets[@]}" || status=1
for p in "${pids[@]}"; do
    SERVE_PID="$p"
    serve_stop || status=1
done
pids=()
exit "$status"
