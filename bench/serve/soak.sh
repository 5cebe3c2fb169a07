#!/usr/bin/env bash
# Soak test of `trainer serve`: `bash bench/serve/soak.sh [--clients N] [--minutes M]`
# (defaults 8 clients, 5 minutes). Fits a small MetaWorld-shaped head, serves it with a 1 MiB
# message limit and runs bench/serve/soak.py against it: valid requests mixed with garbage, NaN,
# oversized, truncated and slow-drip messages and abrupt disconnects. Prints the tables and
# exits non-zero if a valid request failed or the server's memory grew (see soak.py).
set -euo pipefail
# shellcheck source=bench/serve/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"

serve_setup
head="$work/soak-heatmap.amap"
if [ ! -s "$head" ]; then
    echo "== fitting the soak head" >&2
    serve_head "$head" --trans-grid 16x16x8 --steps 30 --hidden 64 --trans-hidden 32 --batch 16
fi
limit=$((1 << 20))
serve_start "$head" --obs-key state --max-message-bytes "$limit"
status=0
"$py" "$root/bench/serve/soak.py" --port "$SERVE_PORT" --pid "$SERVE_PID" \
    --max-message-bytes "$limit" "$@" || status=1
serve_stop || status=1
exit "$status"
