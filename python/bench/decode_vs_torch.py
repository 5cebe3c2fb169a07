"""Decoding one action chunk from Python: the Rust core (`HeadSpec.decode`) against the
`torch.topk` path a PyTorch user would write, in the same process, on the same logits.

LIBERO grids (translation 48x48x24 over [-1.2, 1.2], rotation 24^3 over [-1, 1], one gripper
logit), decoder `topk:10:1.0`, an 8-slot chunk of `xyz rpy g` actions in robot units. Rounds
alternate the two sides; each round times `--calls` calls and reports the mean per call; the
figures are the medians over rounds. Both sides run on one thread (torch.set_num_threads(1)).
The script checks that both decode the same actions, prints a Markdown table and, with
`--check`, exits 1 if the core is not at least `--target` times faster per chunk.

    python python/bench/decode_vs_torch.py [--rounds 15] [--calls 200] [--check]
"""

import argparse
import platform
import statistics
import sys
import time

import numpy as np
import torch

import actionmap

K, TEMP, SLOTS = 10, 1.0, 8


def logits(grid, rng, slots):
    """Gaussian noise plus one peaked blob per slot (what a trained head emits)."""
    c = grid.centers()
    peak = rng.uniform(-0.8, 0.8, size=(slots, 1, 3)).astype(np.float32)
    d2 = ((c[None] - peak) ** 2).sum(-1)
    return (rng.standard_normal((slots, grid.bins)) + 12.0 * np.exp(-d2 / 0.02)).astype(np.float32)


def torch_decoder(spec):
    """The PyTorch path: top-k, softmax over those k, weighted mean of their centers, gripper
    sign, then q01/q99 back to robot units."""
    tc = torch.from_numpy(spec.trans_grid.centers())
    rc = torch.from_numpy(spec.rot_grid.centers())
    q01, q99 = torch.tensor(spec.q01[:6]), torch.tensor(spec.q99[:6])
    g_open, g_close = spec.gripper

    def branch(z, centers):
        v, i = torch.topk(z, K, dim=-1)
        w = torch.softmax(v / TEMP, dim=-1)
        return (w.unsqueeze(-1) * centers[i]).sum(-2)

    def decode(trans, rot, grip):
        u = torch.cat([branch(trans, tc), branch(rot, rc)], dim=-1)
        a = 0.5 * (u + 1.0) * (q99 - q01) + q01
        g = torch.where(grip[..., :1] > 0, g_close, g_open)
        return torch.cat([a, g], dim=-1)

    return decode


def per_call(fn, calls):
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--target", type=float, default=10.0)
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    spec = actionmap.HeadSpec.create("xyz rpy g", [-0.9] * 6 + [-1.0], [0.9] * 6 + [1.0], SLOTS, 64,
                                     trans_grid=[48, 48, 24], rot_grid=[24, 24, 24], sigma=0.1)
    rng = np.random.default_rng(0)
    rows = []
    for slots in (SLOTS, 1):
        trans, rot = logits(spec.trans_grid, rng, slots), logits(spec.rot_grid, rng, slots)
        grip = rng.standard_normal((slots, 1)).astype(np.float32)
        tt, tr, tg = (torch.from_numpy(x) for x in (trans, rot, grip))
        dec = torch_decoder(spec)
        want = spec.decode(trans, rot, grip, "topk:10:1.0")
        with torch.no_grad():
            got = dec(tt, tr, tg).numpy()
        err = float(np.abs(got - want).max())
        if err > 1e-4:
            sys.exit(f"the two paths disagree by {err}")
        sides = {
            "core": lambda: spec.decode(trans, rot, grip, "topk:10:1.0"),
            "torch": lambda: dec(tt, tr, tg),
        }
        times = {k: [] for k in sides}
        with torch.no_grad():
            for f in sides.values():
                per_call(f, max(a.calls // 10, 1))  # warm-up
            for r in range(a.rounds):
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for k in order:
                    times[k].append(per_call(sides[k], a.calls))
        med = {k: statistics.median(v) * 1e6 for k, v in times.items()}
        rows.append((slots, med["core"], med["torch"], med["torch"] / med["core"], err))
    print(f"`python python/bench/decode_vs_torch.py` on {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}, torch {torch.__version__}, one thread; medians of "
          f"{a.rounds} alternating rounds of {a.calls} calls.\n")
    print("| decode (topk:10:1.0, LIBERO grids) | core via Python (us) | torch.topk path (us) | torch / core | max abs diff |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for slots, c, t, ratio, err in rows:
        what = f"{slots}-slot chunk" if slots > 1 else "one 7-D action"
        print(f"| {what} | {c:.1f} | {t:.1f} | {ratio:.1f}x | {err:.1e} |")
    chunk_ratio = rows[0][3]
    if a.check and chunk_ratio < a.target:
        print(f"target missed: the core is {chunk_ratio:.1f}x faster per chunk, target {a.target}x", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
