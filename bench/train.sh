#!/usr/bin/env bash
# Training throughput of the trainer at the CPU default and at the OFT head (1024-wide input),
# and on one thread at the MetaWorld benchmark's small head (49-D input, trunk 256, 24x24x12,
# batch 32; its GEMM peer single-threaded too): seconds per step (median), achieved GFLOP/s of
# the step's Linear layers against faer's GEMM rate measured in the same process (alternating),
# and peak RSS against params + AdamW moments + activations + one gradient tile. Then the
# training step against PyTorch at the published shape (input 512, trunk 1024, branches
# 1024 / 512, 48x48x24 + 24^3, batch 64 x 8, 68 M parameters): `trainer`'s step (the throughput
# example, no GEMM probe; products split over every core, run on those free at its start; f32
# and `--precision bf16`, the latter only where the CPU has avx512_bf16) and the
# package's PyTorch module (python/bench/train_torch.py, f32 and bf16 autocast, 2 threads, fused
# AdamW; bf16 only on a CPU with bf16 instructions; f32 on one thread as a reference) alternate,
# one process each per round, ROUNDS rounds, with the cores' register-only f32 and bf16 peak
# rates in every round too (the peak example: a shared VM's pace moves them by a third); the
# table gives the medians over rounds of each round's median step, its share of that peak, the
# peak RSS, and the ratios. The same again while another process keeps
# one core busy (a spinning python3). Exits 1 if a target of issue #11 is missed
# (python/bench/train_report.py).
# Usage: bash bench/train.sh [steps]      ROUNDS=N (default 5)   TORCH=0 skips PyTorch
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps=${1:-5}
cargo build --release -q -p actionmap-trainer --example throughput --example peak
bin=target/release/examples/throughput
echo "| head | params | s / step (median) | GFLOP/s | faer GEMM GFLOP/s | % of GEMM | peak RSS (MB) | params+moments+activations+tile (MB) |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|"
row() { awk -F'\t' '{printf "| %s | %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7, $8}'; }
for which in cpu oft; do
    "$bin" "$which" "$steps" | row
done
# The small head trains on one thread in the benchmark (two runs at a time on two cores); more
# steps, since one is ~20 ms.
RAYON_NUM_THREADS=1 "$bin" small "$((steps * 40))" | sed 's/^small/small (1 thread)/' | row

[[ ${TORCH:-1} == 0 ]] && exit 0
rounds=${ROUNDS:-5}
source python/venv.sh
python_venv >&2
python_package >&2
py=$PY_VENV/bin/python
# Every round's line of every side, in the order they ran, kept for a look after the table.
raw=target/train/rounds.tsv
mkdir -p target/train
: >"$raw"
spin=
trap '[[ -n $spin ]] && kill "$spin" 2>/dev/null' EXIT
# Side 0 is the trainer, 1 and 2 PyTorch f32 and bf16, 3 PyTorch f32 on one thread (a reference,
# not a target), 4 the trainer's bf16, 5 the cores' peak rates; each prints name, params,
# s / step (the peak: GFLOP/s), ...
side() {
    case $1 in
        0) "$bin" published "$steps" --no-probe ;;
        1) "$py" python/bench/train_torch.py --dtype f32 --steps "$steps" ;;
        2) "$py" python/bench/train_torch.py --dtype bf16 --steps "$steps" ;;
        3) "$py" python/bench/train_torch.py --dtype f32 --threads 1 --steps "$steps" ;;
        4) "$bin" published "$steps" --no-probe --bf16 ;;
        5) target/release/examples/peak ;;
    esac
}
# PyTorch emulates bf16 autocast on a CPU without bf16 instructions (minutes a step), and the
# trainer's bf16 products fall back to portable code: both bf16 sides are skipped there, and
# the report leaves their rows out.
sides=(0 1 2 3 4 5)
if ! grep -qwE 'avx512_bf16|amx_bf16' /proc/cpuinfo; then
    sides=(0 1 3 5)
    echo "no avx512_bf16 / amx_bf16 on this CPU: the bf16 sides (PyTorch autocast, trainer --precision bf16) are skipped" >&2
fi
for load in quiet loaded; do
    if [[ $load == loaded ]]; then
        python3 -c 'while True: pass' &
        spin=$!
    fi
    # The order rotates by round, so that no side always runs first.
    for ((r = 0; r < rounds; r++)); do
        for ((i = 0; i < ${#sides[@]}; i++)); do
            side "${sides[$(((r + i) % ${#sides[@]}))]}" | sed "s/^/$load\t/" >>"$raw"
        done
    done
    if [[ -n $spin ]]; then kill "$spin"; spin=; fi
done
echo
echo "Training step at the published shape, medians over $rounds rounds:"
echo
rc=0
"$py" python/bench/train_report.py "$raw" || rc=$?
echo
echo "Each round's lines, in the order they ran: $raw"
exit "$rc"
