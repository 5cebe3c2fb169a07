#!/usr/bin/env bash
# A long fuzz campaign: every cargo-fuzz target in turn (one at a time, under `nice -n 19`), each
# until FUZZ_RUNS executions (default 10 M) or SECONDS seconds (default 1800), whichever comes
# first, starting from the committed corpus plus freshly generated seeds. Afterwards each
# target's corpus is minimized (libFuzzer's -merge=1) back into fuzz/corpus/TARGET, crash inputs
# stay in fuzz/artifacts/TARGET, and a table of executions, coverage and crashes is printed (and
# written to target/fuzz/campaign/table.md).
#
#   bash fuzz/campaign.sh [SECONDS] [TARGET...]
#   FUZZ_RUNS=N    executions per target (default 10000000)
#   FUZZ_JOBS=N    targets fuzzed at once (default 1; one per core is the most that is fair to
#                  each target's time budget)
#   TMPDIR         where harnesses write their inputs as files (default /dev/shm when it is
#                  writable: `features_file` maps a path, and a disk costs it ~15x its speed)
#   FUZZ_SANITIZER=address|none   (default none: the code under test is safe Rust, where
#                  AddressSanitizer finds nothing a panic would not, at fewer executions per second)
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT=$PWD
LIMIT=${1:-1800}
shift || true
RUNS=${FUZZ_RUNS:-10000000}
JOBS=${FUZZ_JOBS:-1}
if [[ -z ${TMPDIR:-} && -d /dev/shm && -w /dev/shm ]]; then export TMPDIR=/dev/shm; fi
TD=$ROOT/target/fuzz
WORK=$TD/campaign
if [[ -d ${HOME:-/root}/.cargo/bin ]]; then export PATH="${HOME:-/root}/.cargo/bin:$PATH"; fi
if rustup run nightly rustc --version >/dev/null 2>&1; then
    FUZZ_CARGO=(cargo +nightly)
else
    FUZZ_CARGO=(env RUSTC_BOOTSTRAP=1 cargo)
fi
if [[ $# -gt 0 ]]; then
    TARGETS=("$@")
else
    mapfile -t TARGETS < <("${FUZZ_CARGO[@]}" fuzz list)
fi

SANITIZER=${FUZZ_SANITIZER:-none}
"${FUZZ_CARGO[@]}" fuzz build --sanitizer "$SANITIZER" --target-dir "$TD/campaign-build"
rm -rf "$WORK/seeds"
"${FUZZ_CARGO[@]}" run --quiet --manifest-path fuzz/Cargo.toml \
    -p actionmap-fuzz-harness --bin write_seeds --target-dir "$TD" -- "$WORK/seeds"
host=$(rustc -vV | sed -n 's/^host: //p')

# One target's campaign; its table row goes to $WORK/TARGET/row.
campaign() {
    local t=$1 bin dir before start took execs cov ft crashes files kib
    bin=$TD/campaign-build/$host/release/$t
    dir=$WORK/$t
    rm -rf "$dir"
    mkdir -p "$dir/corpus" "fuzz/artifacts/$t" "fuzz/corpus/$t"
    cp -r "fuzz/corpus/$t/." "$dir/corpus/"
    cp -r "$WORK/seeds/$t/." "$dir/corpus/"
    before=$(find "fuzz/artifacts/$t" -type f | wc -l)
    echo "== $t: up to $RUNS executions or ${LIMIT}s (log: $dir/log)"
    start=$SECONDS
    # A crash ends the run early; the table says so.
    nice -n 19 "$bin" "$dir/corpus" -runs="$RUNS" -max_total_time="$LIMIT" \
        -print_final_stats=1 -artifact_prefix="fuzz/artifacts/$t/" </dev/null >"$dir/log" 2>&1 || true
    took=$((SECONDS - start))
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$dir/log" | tail -n 1)
    cov=$(grep -oE 'cov: [0-9]+' "$dir/log" | tail -n 1 | cut -d' ' -f2)
    ft=$(grep -oE 'ft: [0-9]+' "$dir/log" | tail -n 1 | cut -d' ' -f2)
    crashes=$(($(find "fuzz/artifacts/$t" -type f | wc -l) - before))
    # Minimize: keep the smallest inputs that reach every feature the committed corpus and
    # this run's corpus reach together.
    rm -rf "$dir/min"
    mkdir -p "$dir/min"
    nice -n 19 "$bin" -merge=1 "$dir/min" "fuzz/corpus/$t" "$dir/corpus" </dev/null \
        >"$dir/merge.log" 2>&1
    rm -rf "fuzz/corpus/$t"
    mv "$dir/min" "fuzz/corpus/$t"
    files=$(find "fuzz/corpus/$t" -type f | wc -l)
    kib=$(( $(find "fuzz/corpus/$t" -type f -printf '%s\n' | awk '{s += $1} END {print s + 0}') / 1024 ))
    echo "| \`$t\` | ${execs:-0} | $took | $(( ${execs:-0} / (took > 0 ? took : 1) )) | ${cov:-?} | ${ft:-?} | $files ($kib KiB) | $crashes |" \
        | tee "$dir/row"
}

for t in "${TARGETS[@]}"; do
    while [[ $(jobs -rp | wc -l) -ge $JOBS ]]; do wait -n; done
    campaign "$t" &
done
wait
rows=()
for t in "${TARGETS[@]}"; do rows+=("$(cat "$WORK/$t/row")"); done

{
    echo "| target | executions | seconds | exec/s | edges (cov) | features (ft) | minimized corpus (files, KiB) | new crashes |"
    echo "|---|---:|---:|---:|---:|---:|---:|---:|"
    printf '%s\n' "${rows[@]}"
} | tee "$WORK/table.md"
