#!/usr/bin/env bash
# The decode benchmark, end to end, in one command: `bash bench/decode.sh`.
#
# 1. generates the benchmark logits once, in Rust (infer/examples/bench_logits.rs), as raw f32
#    files under target/bench-logits/, with the core's own decoded actions and the fast-exp
#    decoding error;
# 2. runs the Criterion benchmark infer/benches/decode.rs (same generator) pinned to one core:
#    the host path (kernels dispatched for this CPU), the core's portable path, and the
#    read-once floor (the chunk-maxima pass alone);
# 3. times the numpy path (bench/decode_numpy.py, numpy pinned by bench/requirements.txt, in the
#    venv target/bench-venv) and the PyTorch path (bench/decode_torch.py, torch.topk; pinned by
#    bench/requirements-torch.txt, in target/torch-venv, ~7 GB the first time) on those same
#    logits, pinned to the same core with one BLAS/OpenMP/torch thread;
# 4. runs DECODE_ROUNDS - 1 more rounds of the checked sides alone, alternated: the host
#    path's action and chunk on every ordering, then torch.topk's on the random and noise
#    logits (the machine's pace drifts by 10 % between runs, and a disturbed round runs every
#    case ~1.6x slow, so one round is one draw);
# 5. prints a Markdown table of the medians (bench/decode_report.py) and exits non-zero if a
#    target is missed (the per-slot times, their ratios to random and the torch.topk ratios on
#    their medians over the rounds): every
#    ordering (noise included) <= 6 us per 7-D action and per slot of
#    the 8-slot chunk, >= 15x the torch.topk path on the random and noise logits, adversarial
#    orderings within 3x of random (the top-k decoder, and the mode-seeking and chain decoders
#    beside topk:64:1.0), numpy at least 10x slower on the random logits.
#
# About 7 minutes once built and installed (the first run builds in release and installs both
# venvs).
#
# Environment: BENCH_CPU (core to pin to, default 1), BENCH_ARGS (extra Criterion arguments,
# e.g. "--measurement-time 5"), PYTHON (interpreter for the venvs, default python3.11),
# BENCH_VENV (default target/bench-venv), TORCH_VENV (default target/torch-venv),
# NUMPY_BUDGET (seconds per numpy and per torch timing, default 0.6), DECODE_ROUNDS (rounds of
# the torch.topk ratio, default 5),
# RUSTFLAGS and CARGO_TARGET_DIR as usual; for a target-cpu=native run use its own target dir:
#   CARGO_TARGET_DIR=target/native RUSTFLAGS="-C target-cpu=native" bash bench/decode.sh
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
target="${CARGO_TARGET_DIR:-$root/target}"
case "$target" in /*) ;; *) target="$root/$target" ;; esac
# Absolute: Criterion runs in core/, the numpy script here.
export CARGO_TARGET_DIR="$target"
logits="$target/bench-logits"
venv="${BENCH_VENV:-$root/target/bench-venv}"
export CRITERION_HOME="$target/criterion"
cpu="${BENCH_CPU:-1}"

pin=()
if command -v taskset >/dev/null 2>&1 && taskset -c "$cpu" true 2>/dev/null; then
    pin=(taskset -c "$cpu")
else
    echo "decode.sh: taskset or CPU $cpu unavailable, running unpinned" >&2
fi
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

echo "== building (release) and generating the logits" >&2
cargo build --release --quiet -p actionmap-infer --example bench_logits
cargo bench --quiet -p actionmap-infer --bench decode --no-run
${pin[@]+"${pin[@]}"} cargo run --release --quiet -p actionmap-infer --example bench_logits -- "$logits" >&2

# shellcheck source=python/venv.sh
source python/venv.sh
pinned_venv "$venv" bench/requirements.txt >&2
# shellcheck source=bench/torch_env.sh
source bench/torch_env.sh
torch_setup

load_start="$(cut -d' ' -f1-3 /proc/loadavg)"
echo "== criterion (pinned: ${pin[*]:-no}; load average $load_start)" >&2
for g in decode_action decode_chunk8 portable_action portable_chunk8 read_once decode_confidence \
    softargmax confidence multimodal_chunk8; do
    rm -rf "${CRITERION_HOME:?}/$g"
done
# shellcheck disable=SC2086 # BENCH_ARGS is a list of words on purpose
${pin[@]+"${pin[@]}"} cargo bench --quiet -p actionmap-infer --bench decode -- ${BENCH_ARGS:-} >&2

echo "== numpy (pinned: ${pin[*]:-no})" >&2
${pin[@]+"${pin[@]}"} "$venv/bin/python" bench/decode_numpy.py "$logits" \
    --out "$logits/numpy.json" --budget "${NUMPY_BUDGET:-0.6}" >&2

echo "== torch (pinned: ${pin[*]:-no})" >&2
${pin[@]+"${pin[@]}"} "$torch_py" bench/decode_torch.py "$logits" \
    --out "$logits/torch.json" --budget "${NUMPY_BUDGET:-0.6}" >&2

rounds="${DECODE_ROUNDS:-5}"
rm -rf "${logits:?}/rounds"
for ((r = 2; r <= rounds; r++)); do
    echo "== round $r of $rounds: the host path (every ordering), then torch.topk (random and noise)" >&2
    # shellcheck disable=SC2086 # BENCH_ARGS is a list of words on purpose
    CRITERION_HOME="$logits/rounds/$r" ${pin[@]+"${pin[@]}"} cargo bench --quiet \
        -p actionmap-infer --bench decode -- '^decode_(action|chunk8)/' \
        ${BENCH_ARGS:-} >&2
    ${pin[@]+"${pin[@]}"} "$torch_py" bench/decode_torch.py "$logits" --cases random,noise \
        --out "$logits/rounds/$r/torch.json" --budget "${NUMPY_BUDGET:-0.6}" >&2
done

# The table goes to stdout and to $logits/table.md; the exit status is the report's.
"$venv/bin/python" bench/decode_report.py --criterion "$CRITERION_HOME" --logits "$logits" \
    --command "bash bench/decode.sh" --pinned "${pin[*]:-unpinned}" --rustflags "${RUSTFLAGS:-}" \
    --load "$load_start at the start, $(cut -d' ' -f1-3 /proc/loadavg) at the end" \
    | tee "$logits/table.md"
exit "${PIPESTATUS[0]}"
