"""Markdown table of the decode benchmark; exits 1 if a target is missed.

Reads Criterion's ``GROUP/CASE/new/estimates.json`` medians and the ``numpy.json``,
``torch.json`` and ``fast_exp.json`` that ``bench/decode.sh`` leaves in the logits directory.
Targets (the host path: kernels dispatched for this CPU, default decoder ``topk:10:1.0``): one
7-D action <= 6 us median and the 8-slot chunk <= 6 us per slot, for every ordering (``noise``
included); at least 15x faster than the ``torch.topk`` path, per action and per chunk, for every
ordering a head emits (``random``, a trained head's, and ``noise``, an untrained or uncertain
one's; the monotone and all-equal orderings are reported: ``topk`` is at its fastest on
presorted input); every adversarial ordering within 3x of random; numpy >= 10x slower on the
random logits (the other orderings are reported: ``argpartition`` is fastest on presorted input).
Each row also says how far it is from the floor: the measured read-once pass (every logit
loaded and compared once) and the ~2 us of reading the 276 KB of one action's logits from L2.
The time per slot of every ordering, its ratio to random and, on the ``random`` and ``noise``
logits, the ``torch.topk`` ratio are checked on their medians over the rounds: the full run,
then the ``rounds/N/`` that ``bench/decode.sh`` adds (Criterion's estimates of every ordering and
a ``torch.json`` of the two a head emits, the two sides alternated).
"""

import argparse
import json
import os
import platform
import statistics
import sys

CASES = ["random", "ascending", "descending", "equal", "noise"]
# What a head emits: trained (a peak in noise) and untrained or uncertain (noise alone).
HEAD_CASES = ["random", "noise"]
ACTION_US = 6.0
SLOT_US = 6.0
TORCH_X = 15.0
ADVERSARIAL_X = 3.0
NUMPY_X = 10.0
# 276 KB (55,296 + 13,824 f32 logits) at the ~140 GB/s an L2 streams to one core.
FLOOR_US = 2.0


def median_us(criterion, group, case):
    path = os.path.join(criterion, group, case, "new", "estimates.json")
    with open(path) as f:
        return json.load(f)["median"]["point_estimate"] / 1000.0


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--criterion", required=True)
    ap.add_argument("--logits", required=True)
    ap.add_argument("--command", default="bash bench/decode.sh")
    ap.add_argument("--pinned", default="")
    ap.add_argument("--rustflags", default="")
    ap.add_argument("--load", default="")
    args = ap.parse_args()

    def load(name):
        with open(os.path.join(args.logits, name)) as f:
            return json.load(f)

    numpy, torch, fast = load("numpy.json"), load("torch.json"), load("fast_exp.json")
    crit = args.criterion
    rounds_dir = os.path.join(args.logits, "rounds")
    extra = sorted((os.path.join(rounds_dir, r) for r in os.listdir(rounds_dir)),
                   key=lambda p: int(os.path.basename(p))) if os.path.isdir(rounds_dir) else []
    with_torch = [(crit, torch)]
    for r in extra:
        with open(os.path.join(r, "torch.json")) as f:
            with_torch.append((r, json.load(f)))

    missed = []
    rows = []
    round_rows = []
    groups = [("decode_action", "portable_action", "action", "one 7-D action", "action_us", 1),
              ("decode_chunk8", "portable_chunk8", "chunk8", "8-slot chunk", "chunk8_us", 8)]
    for group, portable, floor_case, unit, key, slots in groups:
        rust = {c: median_us(crit, group, c) for c in CASES}
        floor = median_us(crit, "read_once", floor_case) / slots
        base = rust["random"]
        # Every round's time of every ordering (round 1 is the full run).
        ours = {c: [median_us(where, group, c) for where, _ in with_torch] for c in CASES}
        for c in CASES:
            per_slot = rust[c] / slots
            port = median_us(crit, portable, c) / slots
            np_us, t_us = numpy["cases"][c][key], torch["cases"][c][key]
            vs_random = rust[c] / base
            rows.append(
                f"| {unit}, {c} | {rust[c]:.2f} | {per_slot:.2f} | {port:.2f} | {vs_random:.2f}x "
                f"| {per_slot / floor:.1f}x | {per_slot / FLOOR_US:.1f}x | {np_us:.1f} "
                f"| {np_us / rust[c]:.0f}x | {t_us:.1f} | {t_us / rust[c]:.1f}x |")
            limit = ACTION_US if slots == 1 else SLOT_US
            slot_mid = statistics.median(ours[c]) / slots
            rel_mid = statistics.median(us / r for us, r in zip(ours[c], ours["random"]))
            if c in HEAD_CASES:
                ratios = [t["cases"][c][key] / us for us, (_, t) in zip(ours[c], with_torch)]
                mid = statistics.median(ratios)
                round_rows.append(
                    f"| {unit}, {c} | "
                    + " | ".join(f"{x:.1f}x, {us / slots:.2f}" for x, us in zip(ratios, ours[c]))
                    + f" | **{mid:.1f}x, {slot_mid:.2f}** |")
                if mid < TORCH_X:
                    missed.append(f"{group}/{c}: only {mid:.2f}x the torch.topk path, the median "
                                  f"of {len(ratios)} rounds (< {TORCH_X:g}x)")
            else:
                round_rows.append(
                    f"| {unit}, {c} | " + " | ".join(f"{us / slots:.2f}" for us in ours[c])
                    + f" | **{slot_mid:.2f}** |")
            if slot_mid > limit:
                missed.append(f"{group}/{c}: {slot_mid:.2f} us per slot, the median of "
                              f"{len(ours[c])} rounds (> {limit:g} us)")
            if c != "random" and rel_mid > ADVERSARIAL_X:
                missed.append(f"{group}/{c} is {rel_mid:.2f}x random, the median of "
                              f"{len(ours[c])} rounds (> {ADVERSARIAL_X}x)")
            if c == "random" and np_us / rust[c] < NUMPY_X:
                missed.append(f"{group}/{c}: numpy only {np_us / rust[c]:.1f}x slower "
                              f"(< {NUMPY_X}x)")

    multi = []
    for name, spec in [("topk64", "topk:64:1.0"), ("mode", "mode:64:0.3:1.0"),
                       ("chain", "chain:64:0.3:0.2:1.0")]:
        us = {c: median_us(crit, "multimodal_chunk8", f"{name}-{c}") for c in CASES}
        multi.append((name, spec, us))
    peer = multi[0][2]
    for name, spec, us in multi[1:]:
        for c in CASES:
            if c != "random" and us[c] / us["random"] > ADVERSARIAL_X:
                missed.append(f"{spec} on {c} is {us[c] / us['random']:.2f}x random "
                              f"(> {ADVERSARIAL_X}x)")

    exact = median_us(crit, "softargmax", "exact")
    quick = median_us(crit, "softargmax", "fast")
    both = median_us(crit, "decode_confidence", "action")
    floor_action = median_us(crit, "read_once", "action")
    sa, tk = fast["softargmax"], fast["topk"]

    flags = f"RUSTFLAGS=`{args.rustflags}`" if args.rustflags.strip() else "default RUSTFLAGS"
    print(f"`{args.command}` on {cpu_name()}, {args.pinned or 'unpinned'}, {flags}; "
          f"numpy {numpy['numpy']} on Python {numpy['python']}; torch {torch['torch']} "
          f"({torch['threads']} thread); medians; load average {args.load or 'not recorded'}.")
    print()
    print("| case | Rust (us) | per slot | portable per slot | vs random | vs read-once "
          "| vs 2 us floor | numpy (us) | numpy / Rust | torch.topk (us) | torch / Rust |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))
    print()
    n = len(with_torch)
    print(f"The Rust time per slot (us) and, on the logits a head emits, `torch.topk` / Rust in "
          f"{n} rounds, the two sides alternated (round 1 is the table above; the targets are "
          "on the medians):")
    print()
    print("| case | " + " | ".join(f"round {i + 1}" for i in range(n)) + " | median |")
    print("| --- |" + " ---: |" * (n + 1))
    print("\n".join(round_rows))
    print()
    print("| 8-slot chunk | " + " | ".join(CASES) + " | worst / random | "
          "random vs `topk:64:1.0` |")
    print("| --- |" + " ---: |" * (len(CASES) + 2))
    for name, spec, us in multi:
        worst = max(us[c] for c in CASES[1:]) / us["random"]
        print(f"| `{spec}` | " + " | ".join(f"{us[c]:.1f} us" for c in CASES)
              + f" | {worst:.2f}x | {us['random'] / peer['random']:.2f}x |")
    print(f"Read-once pass (every logit of one action loaded and compared once, the same "
          f"kernels): {floor_action:.2f} us; one action and its confidence "
          f"(`HeadSpec::decode_slot`, the server's per-slot work): {both:.2f} us.")
    print()
    print("| full-grid soft-argmax, 48x48x24, T = 1 | median (us) | speed-up | "
          "max abs error | mean abs error |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(f"| `softargmax:1.0` (libm `expf`) | {exact:.1f} | 1.00x | 0 | 0 |")
    print(f"| `softargmax:1.0:fast` | {quick:.1f} | {exact / quick:.2f}x | {sa['max_abs']:.1e} "
          f"| {sa['mean_abs']:.1e} |")
    print()
    print(f"Errors in normalized units, against the exact decoder, over {fast['heatmaps']} random "
          f"heatmaps; `topk:10:1.0:fast` differs from `topk:10:1.0` by at most "
          f"{tk['max_abs']:.1e}. numpy matches the crate to {numpy['max_abs_diff_vs_rust']:.1e}, "
          f"torch to {torch['max_abs_diff_vs_rust']:.1e} (all-equal logits excepted: "
          "`argpartition` and `topk` break ties their own way).")
    if missed:
        print()
        for m in missed:
            print(f"TARGET MISSED: {m}")
        sys.exit(1)
    print()
    print(f"All targets met: every ordering <= {ACTION_US:g} us per action and per slot, "
          f">= {TORCH_X:g}x torch.topk on the random and noise logits (the median of "
          f"{len(with_torch)} rounds), adversarial <= {ADVERSARIAL_X:g}x random, numpy >= "
          f"{NUMPY_X:g}x slower on the random logits.")


if __name__ == "__main__":
    main()
