#!/usr/bin/env bash
# Builds the Cortex-M7 firmware (firmware-sim/mcu) and runs it under QEMU's mps2-an500, then
# checks its output against the host run of the same scenario (same controller and core code,
# built for x86-64): every decoded action and every printed setpoint must match bit for bit.
# Exits with the firmware's status if it failed, 1 on a mismatch, 0 when everything matches.
#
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
cargo run --quiet --release -p firmware-sim -- --mcu-expected "$OUT/expected.txt"

# -icount shift=0: virtual time advances 1 ns per instruction, so the SysTick counts the image
# prints (25 MHz, 1 tick per 40 instructions; QEMU has no DWT cycle counter) are deterministic.
status=0
timeout "${QEMU_TIMEOUT:-120}" qemu-system-arm -machine mps2-an500 -cpu cortex-m7 -nographic \
    -semihosting-config enable=on,target=native -icount shift=0 -kernel "$ELF" \
    >"$OUT/firmware.txt" || status=$?
grep '^bench ' "$OUT/firmware.txt" || true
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
size=$(command -v llvm-size || command -v arm-none-eabi-size || command -v size)
"$size" -A "$ELF" | grep -E '^(\.vector_table|\.text|\.rodata|\.data|\.bss|\.uninit) ' || true
