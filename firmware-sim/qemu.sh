#!/usr/bin/env bash
# Builds the Cortex-M7 firmware (firmware-sim/mcu) and runs it under QEMU's mps2-an500, then
# checks its output against the host run of the same scenario (same controller and core code,
# built for x86-64): every decoded action and every printed setpoint must match bit for bit.
# Then prints the worst unit of work of each kind the controller runs (forward, decode,
# confidence, chain, and the tick's own interpolate/limit work), in instructions, against the
# budget of 50k instructions per unit.
# Exits with the firmware's status if it failed, 1 on a mismatch or a unit over the budget, 0
# when everything matches and fits.
#
#   UNIT_BUDGET=N    instructions one unit may take (default 50000)
#   QEMU_TIMEOUT=S   seconds before the emulator is killed (default 120)
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT=$PWD
OUT=$ROOT/target/firmware-sim/qemu
ELF=$ROOT/target/mcu/thumbv7em-none-eabihf/release/actionmap-mcu
mkdir -p "$OUT"

command -v qemu-system-arm >/dev/null || {
    echo "error: qemu-system-arm not found (apt-get install qemu-system-arm)" >&2
    exit 1
}
(cd firmware-sim/mcu && cargo build --release --locked)
BUDGET=${UNIT_BUDGET:-50000}
cargo run --quiet --release -p firmware-sim -- --mcu-expected "$OUT/expected.txt"

# -icount shift=0: virtual time advances 1 ns per instruction, so the SysTick counts the image
# prints (25 MHz, 1 tick per 40 instructions; QEMU has no DWT cycle counter) are deterministic.
status=0
timeout "${QEMU_TIMEOUT:-120}" qemu-system-arm -machine mps2-an500 -cpu cortex-m7 -nographic \
    -semihosting-config enable=on,target=native -icount shift=0 -kernel "$ELF" \
    >"$OUT/firmware.txt" || status=$?
grep '^bench ' "$OUT/firmware.txt" | grep -v '^bench unit ' || true
if [[ $status -ne 0 ]]; then
    tail -n 20 "$OUT/firmware.txt" >&2
    echo "error: the firmware exited with status $status (output: $OUT/firmware.txt)" >&2
    exit "$status"
fi
grep -v '^bench ' "$OUT/firmware.txt" >"$OUT/compared.txt"
if ! diff -u "$OUT/expected.txt" "$OUT/compared.txt" >"$OUT/diff.txt"; then
    head -n 40 "$OUT/diff.txt" >&2
    echo "error: firmware output differs from the host run (full diff: $OUT/diff.txt)" >&2
    exit 1
fi
echo "firmware matches the host: $(grep -c '^action ' "$OUT/compared.txt") decoded actions, $(grep -c '^tick ' "$OUT/compared.txt") setpoints, bit for bit"
# SysTick counts 1 per 40 instructions under -icount shift=0 (25 MHz at 1 instruction/ns).
echo
echo "worst unit of work per kind (instructions under QEMU -icount, default Config::unit sizes; $OUT/firmware.txt has every grid and decoder)"
over=$(awk -v budget="$BUDGET" '
    /^bench unit kind=/ {
        for (i = 3; i <= NF; i++) { split($i, kv, "="); f[kv[1]] = kv[2] }
        k = f["kind"]; w = f["worst"] * 40
        if (!(k in worst) || w > worst[k]) { worst[k] = w; at[k] = f["grid"] " " f["logits"] " " f["decoder"] }
        units[k] += (f["units"] == "-" ? 0 : f["units"])
    }
    END {
        printf "| %-17s | %12s | %8s | %-4s | %s\n", "kind", "worst instr", "budget", "ok", "at (grid, logits, decoder)"
        n = split("forward decode confidence chain interpolate/limit", order, " ")
        bad = 0
        for (j = 1; j <= n; j++) {
            k = order[j]
            if (!(k in worst)) { printf "| %-17s | %12s | %8d | %-4s | not measured\n", k, "-", budget, "FAIL"; bad++; continue }
            ok = worst[k] <= budget ? "yes" : "NO"
            if (ok == "NO") bad++
            printf "| %-17s | %12d | %8d | %-4s | %s\n", k, worst[k], budget, ok, at[k]
        }
        print bad > "/dev/stderr"
    }' "$OUT/firmware.txt" 2>"$OUT/over.txt")
echo "$over"
if [[ "$(cat "$OUT/over.txt")" != "0" ]]; then
    echo "error: $(cat "$OUT/over.txt") kind(s) of unit over the budget of $BUDGET instructions" >&2
    exit 1
fi
size=$(command -v llvm-size || command -v arm-none-eabi-size || command -v size)
"$size" -A "$ELF" | grep -E '^(\.vector_table|\.text|\.rodata|\.data|\.bss|\.uninit) ' || true
