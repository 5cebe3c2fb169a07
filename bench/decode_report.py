"""Markdown table of the decode benchmark; exits 1 if a target is missed.

Reads Criterion's ``GROUP/CASE/new/estimates.json`` medians and the ``numpy.json`` and
``fast_exp.json`` that ``bench/decode.sh`` leaves in the logits directory. Targets: one 7-D
action (random logits) <= 10 us median, every adversarial ordering within 3x of random (per
action and per chunk), numpy >= 10x slower on the random logits (per action and per chunk;
the other orderings are reported: ``argpartition`` is at its fastest on presorted input).
"""

import argparse
import json
import os
import platform
import sys

CASES = ["random", "ascending", "descending", "equal"]
ACTION_US = 10.0
ADVERSARIAL_X = 3.0
NUMPY_X = 10.0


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
    args = ap.parse_args()

    with open(os.path.join(args.logits, "numpy.json")) as f:
        numpy = json.load(f)
    with open(os.path.join(args.logits, "fast_exp.json")) as f:
        fast = json.load(f)

    missed = []
    rows = []
    for group, unit, key in [("decode_action", "one 7-D action", "action_us"),
                             ("decode_chunk8", "8-slot chunk", "chunk8_us")]:
        rust = {c: median_us(args.criterion, group, c) for c in CASES}
        base = rust["random"]
        for c in CASES:
            np_us = numpy["cases"][c][key]
            vs_random = rust[c] / base
            vs_numpy = np_us / rust[c]
            rows.append(f"| {unit}, {c} | {rust[c]:.2f} | {vs_random:.2f}x | {np_us:.1f} "
                        f"| {vs_numpy:.0f}x |")
            if c != "random" and vs_random > ADVERSARIAL_X:
                missed.append(f"{group}/{c} is {vs_random:.2f}x random (> {ADVERSARIAL_X}x)")
            if c == "random" and vs_numpy < NUMPY_X:
                missed.append(f"{group}/{c}: numpy only {vs_numpy:.1f}x slower (< {NUMPY_X}x)")
        if group == "decode_action" and base > ACTION_US:
            missed.append(f"one 7-D action takes {base:.2f} us (> {ACTION_US} us)")

    multi = []
    for name, spec in [("topk64", "topk:64:1.0"), ("mode", "mode:64:0.3:1.0"),
                       ("chain", "chain:64:0.3:0.2:1.0")]:
        us = {c: median_us(args.criterion, "multimodal_chunk8", f"{name}-{c}") for c in CASES}
        multi.append((name, spec, us))
    peer = multi[0][2]
    for name, spec, us in multi[1:]:
        for c in CASES:
            if c != "random" and us[c] / us["random"] > ADVERSARIAL_X:
                missed.append(f"{spec} on {c} is {us[c] / us['random']:.2f}x random "
                              f"(> {ADVERSARIAL_X}x)")

    exact = median_us(args.criterion, "softargmax", "exact")
    quick = median_us(args.criterion, "softargmax", "fast")
    sa, tk = fast["softargmax"], fast["topk"]

    flags = f"RUSTFLAGS=`{args.rustflags}`" if args.rustflags.strip() else "default RUSTFLAGS"
    print(f"`{args.command}` on {cpu_name()}, {args.pinned or 'unpinned'}, {flags}; "
          f"numpy {numpy['numpy']} on Python {numpy['python']}; medians.")
    print()
    print("| case | Rust median (us) | vs random | numpy median (us) | numpy / Rust |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))
    print()
    print("| 8-slot chunk | " + " | ".join(CASES) + " | worst / random | "
          "random vs `topk:64:1.0` |")
    print("| --- |" + " ---: |" * (len(CASES) + 2))
    for name, spec, us in multi:
        worst = max(us[c] for c in CASES[1:]) / us["random"]
        print(f"| `{spec}` | " + " | ".join(f"{us[c]:.1f} us" for c in CASES)
              + f" | {worst:.2f}x | {us['random'] / peer['random']:.2f}x |")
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
          f"{tk['max_abs']:.1e}. numpy matches the crate to {numpy['max_abs_diff_vs_rust']:.1e} "
          "(all-equal logits excepted: `argpartition` breaks ties arbitrarily).")
    if missed:
        print()
        for m in missed:
            print(f"TARGET MISSED: {m}")
        sys.exit(1)
    print()
    print(f"All targets met: one action <= {ACTION_US:g} us, adversarial <= {ADVERSARIAL_X:g}x "
          f"random, numpy >= {NUMPY_X:g}x slower on the random logits.")


if __name__ == "__main__":
    main()
