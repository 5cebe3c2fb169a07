#!/usr/bin/env bash
# The host tick's cost, in one command: `bash firmware-sim/tick.sh`.
#
# Runs the simulator in real time (`firmware-sim --seconds 10 --json`, SCHED_FIFO where
# granted) TICK_ROUNDS times on each side, alternated (ABBA, so that the machine's drift
# falls on both): the default, whose ticks start no decode unit after the default budget
# (`--tick-budget-us`, 12 us), and the unit-count pace alone (`--tick-budget-us 0`), the reference
# it is measured against. Prints a Markdown table of each side's runs and medians and the
# paired ratios (python/bench/tick_report.py), and exits non-zero when the default misses a
# target on its median over the rounds: tick compute p99 <= 20 us; or in any of its runs: a
# frame superseded, an allocation in the loop.
#
# About 2 minutes once built. Run it with nothing else on the machine.
#
#   TICK_ROUNDS=N    rounds (default 5)
#   TICK_SECONDS=S   simulated seconds a run (default 10)
#   TICK_ARGS="..."  more firmware-sim arguments for both sides (e.g. "--grid 32x32x16")
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
root=$PWD
out=${CARGO_TARGET_DIR:-$root/target}/firmware-sim/tick
rounds=${TICK_ROUNDS:-5}
seconds=${TICK_SECONDS:-10}
read -r -a extra <<<"${TICK_ARGS:-}"
mkdir -p "$out"
rm -f "$out"/*.json
cargo build --release --quiet -p firmware-sim
sim="${CARGO_TARGET_DIR:-$root/target}/release/firmware-sim"

side() { # side NAME ROUND [ARGS...]: the default side runs the simulator's own defaults
    echo "== round $2: $1" >&2
    "$sim" --seconds "$seconds" "${@:3}" ${extra[@]+"${extra[@]}"} \
        --json "$out/$1.$2.json" >/dev/null
}
for ((r = 1; r <= rounds; r++)); do
    if ((r % 2)); then
        side budget "$r"
        side units "$r" --tick-budget-us 0
    else
        side units "$r" --tick-budget-us 0
        side budget "$r"
    fi
done
python3 python/bench/tick_report.py "$out" "$rounds"
