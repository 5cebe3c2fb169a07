"""Times the numpy decode a user would write, on the Rust benchmark's own logits.

For each chunk slot: ``np.argpartition(-z, k)[:k]``, a softmax over those k logits at
temperature T, the weighted mean of their bin centers (row-major unravel), the same for the
rotation grid, and the sign of the gripper logit. Reads the raw little-endian f32 files that
``cargo run --release -p actionmap-core --example bench_logits`` writes (``meta.json`` and
``CASE.{trans,rot,grip,rust}.f32``), checks its actions against the ones the Rust crate decoded
from the same logits, and prints/writes the median time per 7-D action and per 8-slot chunk.

Usage: decode_numpy.py LOGITS_DIR [--out numpy.json] [--budget SECONDS_PER_TIMING]
Run it through ``bash bench/decode.sh``, which pins it to one core with one BLAS thread.
"""

import argparse
import json
import os
import statistics
import sys
import timeit

import numpy as np


def axis_centers(shape, lo, hi):
    return [np.linspace(lo, hi, n, dtype=np.float32) for n in shape]


def decode_branch(z, shape, centers, k, t):
    """Top-k soft-argmax of one heatmap, as a user would write it."""
    idx = np.argpartition(-z, k)[:k]
    top = z[idx]
    w = np.exp((top - top.max()) / t)
    w /= w.sum()
    ix, iy, iz = np.unravel_index(idx, shape)
    cx, cy, cz = centers
    return np.array([w @ cx[ix], w @ cy[iy], w @ cz[iz]])


def decode_action(trans, rot, grip, m):
    """One 7-D action: xyz, rpy (normalized units) and the gripper command."""
    t = decode_branch(trans, m["trans_shape"], m["trans_centers"], m["k"], m["temperature"])
    r = decode_branch(rot, m["rot_shape"], m["rot_centers"], m["k"], m["temperature"])
    g = 1.0 if grip[0] > 0 else -1.0
    return np.concatenate([t, r, [g]])


def decode_chunk(trans, rot, grip, m):
    return np.stack([decode_action(trans[s], rot[s], grip[s : s + 1], m) for s in range(len(trans))])


def median_seconds(fn, budget):
    """Median seconds per call over repeats of a timeit loop, sized to about `budget` s."""
    timer = timeit.Timer(fn)
    number, _ = timer.autorange()  # loop size taking >= 0.2 s
    number = max(1, number // 10)  # ~20 ms per repeat
    per_repeat = timer.timeit(number) or 1e-9
    repeat = int(min(200, max(15, budget / per_repeat)))
    return statistics.median(t / number for t in timer.repeat(repeat=repeat, number=number))


def finish(results, worst, out, who):
    """Writes the medians to `out` and fails if `who` decoded the logits unlike the crate."""
    results["max_abs_diff_vs_rust"] = worst
    if out:
        os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
        with open(out, "w") as f:
            json.dump(results, f, indent=1)
    if worst > 1e-4:
        sys.exit(f"{who} and Rust decode the same logits differently (max abs diff {worst:.2e})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logits_dir")
    ap.add_argument("--out", help="write the medians (microseconds) as JSON here")
    ap.add_argument("--budget", type=float, default=0.6, help="seconds per timing")
    args = ap.parse_args()

    d = args.logits_dir
    with open(os.path.join(d, "meta.json")) as f:
        meta = json.load(f)
    m = {
        "trans_shape": tuple(meta["trans_shape"]),
        "rot_shape": tuple(meta["rot_shape"]),
        "trans_centers": axis_centers(meta["trans_shape"], *meta["trans_lo_hi"]),
        "rot_centers": axis_centers(meta["rot_shape"], *meta["rot_lo_hi"]),
        "k": int(meta["k"]),
        "temperature": np.float32(meta["temperature"]),
    }
    chunk = int(meta["chunk"])
    nt, nr = int(np.prod(m["trans_shape"])), int(np.prod(m["rot_shape"]))

    def load(case, part, n):
        a = np.fromfile(os.path.join(d, f"{case}.{part}.f32"), dtype="<f4")
        if a.size != chunk * n:
            sys.exit(f"{case}.{part}.f32: {a.size} values, expected {chunk * n}")
        return a.reshape(chunk, n)

    results = {"numpy": np.__version__, "python": sys.version.split()[0], "cases": {}}
    worst = 0.0
    for case in meta["cases"]:
        trans, rot, grip = load(case, "trans", nt), load(case, "rot", nr), load(case, "grip", 1)
        grip = grip.reshape(chunk)
        rust = load(case, "rust", 7)
        ours = decode_chunk(trans, rot, grip, m)
        # argpartition breaks ties arbitrarily, so all-equal logits decode elsewhere than the
        # crate's lowest-index rule; every other case must agree.
        err = float(np.abs(ours - rust).max())
        if case != "equal":
            worst = max(worst, err)
        t0, r0, g0 = trans[0], rot[0], grip[0:1]
        action = median_seconds(lambda: decode_action(t0, r0, g0, m), args.budget)
        chunk_t = median_seconds(lambda: decode_chunk(trans, rot, grip, m), args.budget)
        results["cases"][case] = {
            "action_us": action * 1e6,
            "chunk8_us": chunk_t * 1e6,
            "max_abs_diff_vs_rust": err,
        }
        print(
            f"numpy {case:>10}: action {action * 1e6:9.1f} us  chunk8 {chunk_t * 1e6:9.1f} us"
            f"  max |numpy - rust| {err:.2e}",
            flush=True,
        )
    finish(results, worst, args.out, "numpy")


if __name__ == "__main__":
    main()
