"""The table of `bench/train.sh`'s training-step comparison, from its raw lines: load, side
name, parameters, seconds per step, then (trainer) GFLOP/s, GEMM rate, % of GEMM, peak RSS,
budget or (PyTorch) peak RSS. Medians over rounds; ratios against the trainer's row.

    python python/bench/train_report.py RAW
"""

import statistics
import sys

TRAINER = "published"
SIDES = {TRAINER: "trainer (f32)", "torch f32": "PyTorch f32", "torch bf16": "PyTorch bf16"}


def main() -> None:
    rows = [line.rstrip("\n").split("\t") for line in open(sys.argv[1]) if line.strip()]
    print("| machine | side | params | s / step | peak RSS (MB) | trainer's speed-up "
          "| trainer's RSS / side's |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for load in ("quiet", "loaded"):
        by_side: dict[str, list[list[str]]] = {}
        for r in rows:
            if r[0] == load:
                by_side.setdefault(r[1], []).append(r)
        if TRAINER not in by_side:
            continue
        # The trainer's line has its peak RSS second to last, PyTorch's last.
        med = {k: (statistics.median(float(r[3]) for r in v),
                   statistics.median(float(r[-2] if k == TRAINER else r[-1]) for r in v),
                   v[0][2], len(v)) for k, v in by_side.items()}
        mine = med[TRAINER]
        for k, name in SIDES.items():
            if k not in med:
                continue
            step, rss, params, n = med[k]
            up = "" if k == TRAINER else f"{step / mine[0]:.2f}x"
            ratio = "" if k == TRAINER else f"{mine[1] / rss:.2f}"
            print(f"| {load} | {name} ({n} rounds) | {params} | {step:.3f} | {rss:.0f} | {up} "
                  f"| {ratio} |")


if __name__ == "__main__":
    main()
