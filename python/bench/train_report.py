"""The table of `bench/train.sh`'s training-step comparison, from its raw lines: load, side
name, parameters, seconds per step, then (trainer) GFLOP/s, GEMM rate, % of GEMM, peak RSS,
budget or (PyTorch) peak RSS; and the cores' register-only peak rates (`peak f32`,
`peak bf16`: name, `-`, GFLOP/s), each side's step shown as a share of the peak of its
precision measured in the same rounds (the step's FLOPs from the trainer's GFLOP/s). Medians
over rounds; each PyTorch side's ratios against the trainer's row of the same precision
(`trainer fit --precision bf16` against autocast, f32 otherwise; the f32 row where the bf16
one is absent), and beside each speed-up target the step it allows as a share of that peak
(above 100 %: out of the cores' reach). Exits 1 if a target of issue #11 is missed: the
trainer's step at least 2x PyTorch f32's and 1.7x PyTorch bf16 autocast's on the quiet
machine, 1.5x PyTorch f32's with one core busy, and its peak RSS at most 0.5x each PyTorch
side's.

    python python/bench/train_report.py RAW
"""

import statistics
import sys

TRAINER = "published"
TRAINER_BF16 = "published bf16"
# PyTorch on one thread: a reference, not a target (what a user who sets
# torch.set_num_threads(1) under load gets); neither its speed nor its RSS is checked.
REFERENCE = "torch f32 1t"
SIDES = {TRAINER: "trainer (f32)", TRAINER_BF16: "trainer (--precision bf16)",
         "torch f32": "PyTorch f32", "torch bf16": "PyTorch bf16",
         REFERENCE: "PyTorch f32, 1 thread"}
# Which trainer row each PyTorch side is held against.
PEER = {"torch bf16": TRAINER_BF16}
# The least speed-up of the trainer over each side, per load; a side absent from the run (bf16
# on a CPU without bf16 instructions) is not checked.
SPEED_UP = {("quiet", "torch f32"): 2.0, ("quiet", "torch bf16"): 1.7,
            ("loaded", "torch f32"): 1.5}
RSS_RATIO = 0.5


def main() -> None:
    rows = [line.rstrip("\n").split("\t") for line in open(sys.argv[1]) if line.strip()]
    print("| machine | side | params | s / step | share of the cores' peak | peak RSS (MB) "
          "| trainer's speed-up | trainer's RSS / side's |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    peaks = []
    missed, met = [], []
    for load in ("quiet", "loaded"):
        by_side: dict[str, list[list[str]]] = {}
        for r in rows:
            if r[0] == load:
                by_side.setdefault(r[1], []).append(r)
        if TRAINER not in by_side:
            continue
        peak = {k: statistics.median(float(r[3]) for r in v)
                for k, v in by_side.items() if k.startswith("peak")}
        peaks += [f"{load}: {k.removeprefix('peak ')} {v:.0f} GFLOP/s" for k, v in peak.items()]
        # The step's FLOPs, GFLOP: the trainer's s / step times its GFLOP/s.
        gflop = statistics.median(float(r[3]) * float(r[4]) for r in by_side[TRAINER])
        # The trainer's lines have their peak RSS second to last, PyTorch's last.
        ours = (TRAINER, TRAINER_BF16)
        med = {k: (statistics.median(float(r[3]) for r in v),
                   statistics.median(float(r[-2] if k in ours else r[-1]) for r in v),
                   v[0][2], len(v)) for k, v in by_side.items()}
        for k, name in SIDES.items():
            if k not in med:
                continue
            peer = PEER.get(k, TRAINER)
            peer = peer if peer in med else TRAINER
            mine = med[peer]
            step, rss, params, n = med[k]
            up = "" if k in ours else f"{step / mine[0]:.2f}x ({SIDES[peer]})"
            ratio = "" if k in ours else f"{mine[1] / rss:.2f}"
            # The peak of the side's products' precision, named in the side's name.
            of = peak.get("peak bf16" if "bf16" in k else "peak f32")
            share = f"{100 * gflop / step / of:.0f} %" if of else "-"
            print(f"| {load} | {name} ({n} rounds) | {params} | {step:.3f} | {share} | {rss:.0f} "
                  f"| {up} | {ratio} |")
            if k in ours:
                continue
            name = f"{name}, {SIDES[peer]}"
            want = SPEED_UP.get((load, k))
            if want is not None:
                # What the target asks of the cores: the step it allows as a share of the peak.
                need = (f", {step / want:.2f} s a step: "
                        f"{100 * gflop * want / step / of:.0f} % of the peak") if of else ""
                line = (f"{load}, against {name}: {step / mine[0]:.2f}x "
                        f"(target >= {want:g}x{need})")
                (met if step / mine[0] >= want else missed).append(line)
            if k == REFERENCE:
                continue
            line = f"{load}, peak RSS against {name}: {mine[1] / rss:.2f}x (target <= {RSS_RATIO:g}x)"
            (met if mine[1] / rss <= RSS_RATIO else missed).append(line)
    print()
    if peaks:
        print("The cores' peak (register-only FMAs / `vdpbf16ps` on every core at once, "
              "`cargo run --release -p actionmap-trainer --example peak`), medians over the "
              "rounds: " + "; ".join(peaks) + ".")
        print()
    for line in met:
        print(f"- met: {line}")
    for line in missed:
        print(f"- MISSED: {line}")
    if missed:
        sys.exit(1)


if __name__ == "__main__":
    main()
