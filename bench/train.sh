#!/usr/bin/env bash
# Training throughput of the trainer at the CPU default and at the OFT head (1024-wide input):
# seconds per step (median), achieved GFLOP/s of the step's Linear layers against faer's GEMM
# rate measured in the same process, and peak RSS against params + grads + AdamW moments +
# activations. Usage: bash bench/train.sh [steps]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps=${1:-5}
cargo build --release -q -p actionmap-trainer --example throughput
bin=target/release/examples/throughput
echo "| head | params | s / step (median) | GFLOP/s | faer GEMM GFLOP/s | % of GEMM | peak RSS (MB) | params+grads+moments+activations (MB) |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|"
for which in cpu oft; do
    "$bin" "$which" "$steps" | awk -F'\t' '{printf "| %s | %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7, $8}'
done
