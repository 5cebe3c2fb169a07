#!/usr/bin/env bash
# openpi-client 0.1.2 (WebsocketClientPolicy, ActionChunkBroker), unchanged, against the real
# `trainer serve`: `bash bench/serve/interop.sh`; exits non-zero if any check fails.
#
# Fits four small heads on generated MetaWorld-shaped data (39-D states, `xyz g` chunks): a
# heatmap head per observation, the same served with another decoder, an L1 head, and a
# heatmap head on per-slot [T, 39] features; writes `trainer predict` for each, starts one server
# per head on a free loopback port and runs bench/serve/interop.py against all of them.
# Environment: see bench/serve/env.sh.
set -euo pipefail
# shellcheck source=bench/serve/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

serve_setup
small=(--steps 30 --batch 16 --hidden 64 --trans-hidden 32 --trans-grid 16x16x8)

echo "== fitting the interop heads" >&2
serve_head "$work/interop-heatmap.amap" "${small[@]}"
serve_head "$work/interop-l1.amap" --head l1 "${small[@]}"
serve_head "$work/interop-slots.amap" --per-slot "${small[@]}"

# name head decoder
runs=(
    "heatmap interop-heatmap -"
    "softargmax interop-heatmap softargmax:0.5"
    "l1 interop-l1 -"
    "per-slot interop-slots -"
)
pids=()
targets=()
for run in "${runs[@]}"; do
    read -r name head decoder <<<"$run"
    path="$work/$head.amap"
    pred="$work/$name.predicted.safetensors"
    flags=()
    [ "$decoder" = "-" ] || flags=(--decoder "$decoder")
    "$trainer" predict "$path" "$work/$head.features.safetensors" -o "$pred" ${flags[@]+"${flags[@]}"}
    serve_start "$path" --obs-key state ${flags[@]+"${flags[@]}"}
    pids+=("$SERVE_PID")
    targets+=("$name=$SERVE_PORT:$work/$head.features.safetensors:$pred")
done
SERVE_PID=""
trap 'for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done' EXIT

echo "== openpi-client against ${#targets[@]} servers" >&2
status=0
"$py" "$root/bench/serve/interop.py" --obs-key state "${targets[@]}" || status=1

for p in "${pids[@]}"; do
    SERVE_PID="$p"
    serve_stop || status=1
done
pids=()
exit "$status"
