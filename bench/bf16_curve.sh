#!/usr/bin/env bash
# Does `trainer fit --precision bf16` train what f32 trains? The bundled MetaWorld MT10 fit
# (the README's main job, metaworld preset) from the same seed three ways: f32 with its products
# split two ways, f32 split one way (another summation order: the floating-point noise of the
# same recipe), and bf16. Prints every validation's loss and MAE and the largest gap of each
# variant to the two-way f32 run; exits 1 if bf16's largest gap in validation loss exceeds
# NOISE_FACTOR (default 3) times the summation-order gap or 2 % of the loss, whichever is larger.
# Usage: bash bench/bf16_curve.sh [steps]     (default 3000; validates every 250)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
steps=${1:-3000}
cargo build --release -q -p actionmap-cli --bin trainer
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
run() {
    local name=$1
    shift
    target/release/trainer fit --steps "$steps" --eval-every 250 --patience 0 --quiet \
        -o "$out/$name.amap" --summary "$out/$name.json" "$@" >/dev/null 2>"$out/$name.log" ||
        { cat "$out/$name.log" >&2; exit 1; }
}
run f32 --threads 2
run f32-1t --threads 1
run bf16 --threads 2 --precision bf16
python3 - "$out" "${NOISE_FACTOR:-3}" <<'PY'
import json, sys
out, factor = sys.argv[1], float(sys.argv[2])
runs = {k: json.load(open(f"{out}/{k}.json"))["validations"] for k in ("f32", "f32-1t", "bf16")}
print("| step | val loss f32 | f32, other order | bf16 | val MAE f32 (m) | other order | bf16 |")
print("|---:|---:|---:|---:|---:|---:|---:|")
for a, b, c in zip(runs["f32"], runs["f32-1t"], runs["bf16"]):
    print(f"| {a['step']} | {a['loss']:.4f} | {b['loss']:.4f} | {c['loss']:.4f} "
          f"| {a['mae']:.5f} | {b['mae']:.5f} | {c['mae']:.5f} |")
def gap(k, key):
    return max(abs(x[key] - y[key]) / abs(y[key]) for x, y in zip(runs[k], runs["f32"]))
order, bf = gap("f32-1t", "loss"), gap("bf16", "loss")
print(f"\nlargest relative gap to f32 in validation loss: other summation order {order:.2%}, "
      f"bf16 {bf:.2%}; in MAE: {gap('f32-1t', 'mae'):.2%}, {gap('bf16', 'mae'):.2%}")
bound = max(factor * order, 0.02)
if bf > bound:
    print(f"MISSED: bf16's gap {bf:.2%} > {bound:.2%} (max({factor:g} x the order's gap, 2 %))")
    sys.exit(1)
print(f"met: bf16's gap {bf:.2%} <= {bound:.2%} (max({factor:g} x the order's gap, 2 %))")
PY
