#!/usr/bin/env bash
# Training throughput of the trainer at the CPU default and at the OFT head (1024-wide input),
# and on one thread at the MetaWorld benchmark's small head (49-D input, trunk 256, 24x24x12,
# batch 32; its GEMM peer single-threaded too): seconds per step (median), achieved GFLOP/s of
# the step's Linear layers against faer's GEMM rate measured in the same process (alternating),
# and peak RSS against params + grads + AdamW moments + activations.
# Usage: bash bench/train.sh [steps]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps=${1:-5}
cargo build --release -q -p actionmap-trainer --example throughput
bin=target/release/examples/throughput
echo "| head | params | s / step (median) | GFLOP/s | faer GEMM GFLOP/s | % of GEMM | peak RSS (MB) | params+grads+moments+activations (MB) |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|"
row() { awk -F'\t' '{printf "| %s | %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7, $8}'; }
for which in cpu oft; do
    "$bin" "$which" "$steps" | row
done
# The small head trains on one thread in the benchmark (two runs at a time on two cores); more
# steps, since one is ~20 ms.
RAYON_NUM_THREADS=1 "$bin" small "$((steps * 40))" | sed 's/^small/small (1 thread)/' | row
