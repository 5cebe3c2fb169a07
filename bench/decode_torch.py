"""Times the PyTorch decode a user would write, on the Rust benchmark's own logits.

One 7-D action: ``torch.topk(z, k)`` of each heatmap, a softmax over those k logits at
temperature T, the weighted mean of their bin centers (a ``[bins, 3]`` table, as the exported
``trans_centers`` / ``rot_centers`` buffers), the sign of the gripper logit. The 8-slot chunk is
the same batched over the slots (``torch.topk(z, k, dim=-1)`` on ``[8, bins]``), which is how
PyTorch code decodes a chunk. Reads ``bench_logits``' raw f32 files, checks its actions against
the Rust crate's and prints / writes the medians per action and per chunk.

Usage: decode_torch.py LOGITS_DIR [--out torch.json] [--budget SECONDS_PER_TIMING] [--cases A,B]
Run it through ``bash bench/decode.sh``, which pins it to one core (one torch thread).
"""

import argparse
import json
import os
import sys

import numpy as np
import torch

from decode_numpy import finish, median_seconds


def centers(shape, lo, hi):
    """[bins, 3] bin centers in row-major flat order."""
    axes = [torch.linspace(lo, hi, n) for n in shape]
    grid = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([g.reshape(-1) for g in grid], dim=-1)


def decode_branch(z, c, k, t):
    """Top-k soft-argmax over the last dimension of z: [..., bins] -> [..., 3]."""
    values, idx = torch.topk(z, k, dim=-1)
    w = torch.softmax(values / t, dim=-1)
    return (w.unsqueeze(-1) * c[idx]).sum(-2)


def decode(trans, rot, grip, m):
    """Actions [..., 7] from logits [..., bins] (one slot, or a chunk batched)."""
    tp = decode_branch(trans, m["trans_centers"], m["k"], m["temperature"])
    rp = decode_branch(rot, m["rot_centers"], m["k"], m["temperature"])
    g = torch.where(grip > 0, 1.0, -1.0)
    return torch.cat([tp, rp, g], dim=-1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logits_dir")
    ap.add_argument("--out", help="write the medians (microseconds) as JSON here")
    ap.add_argument("--budget", type=float, default=0.6, help="seconds per timing")
    ap.add_argument("--cases", help="comma-separated cases to time (default: every case)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    d = args.logits_dir
    with open(os.path.join(d, "meta.json")) as f:
        meta = json.load(f)
    m = {
        "trans_centers": centers(meta["trans_shape"], *meta["trans_lo_hi"]),
        "rot_centers": centers(meta["rot_shape"], *meta["rot_lo_hi"]),
        "k": int(meta["k"]),
        "temperature": float(meta["temperature"]),
    }
    chunk = int(meta["chunk"])
    nt, nr = len(m["trans_centers"]), len(m["rot_centers"])

    def load(case, part, n):
        a = np.fromfile(os.path.join(d, f"{case}.{part}.f32"), dtype="<f4")
        if a.size != chunk * n:
            sys.exit(f"{case}.{part}.f32: {a.size} values, expected {chunk * n}")
        return torch.from_numpy(a.reshape(chunk, n))

    results = {"torch": torch.__version__, "threads": torch.get_num_threads(), "cases": {}}
    worst = 0.0
    with torch.inference_mode():
        cases = meta["cases"]
        if args.cases:
            cases = args.cases.split(",")
            unknown = sorted(set(cases) - set(meta["cases"]))
            if unknown:
                sys.exit(f"--cases: no logits for {', '.join(unknown)} in {d}")
        for case in cases:
            trans, rot, grip = load(case, "trans", nt), load(case, "rot", nr), load(case, "grip", 1)
            rust = load(case, "rust", 7)
            ours = decode(trans, rot, grip, m)
            # topk breaks ties its own way, so all-equal logits decode elsewhere than the
            # crate's lowest-index rule; every other case must agree.
            err = float((ours - rust).abs().max())
            if case != "equal":
                worst = max(worst, err)
            t0, r0, g0 = trans[0], rot[0], grip[0]
            action = median_seconds(lambda: decode(t0, r0, g0, m), args.budget)
            chunk_t = median_seconds(lambda: decode(trans, rot, grip, m), args.budget)
            results["cases"][case] = {
                "action_us": action * 1e6,
                "chunk8_us": chunk_t * 1e6,
                "max_abs_diff_vs_rust": err,
            }
            print(f"torch {case:>10}: action {action * 1e6:9.1f} us  chunk8 {chunk_t * 1e6:9.1f} us"
                  f"  max |torch - rust| {err:.2e}", flush=True)
    finish(results, worst, args.out, "PyTorch")


if __name__ == "__main__":
    main()
