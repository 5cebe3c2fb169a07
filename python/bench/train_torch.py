"""The PyTorch side of `bench/train.sh`'s training-step comparison: the package's own module
(`actionmap.torch.ActionMapHead` and its loss, the layers and soft cross-entropy `trainer fit`
trains, checked against it in python/tests/test_torch.py) stepped by `torch.optim.AdamW`
(`fused=True`, its fastest CPU path) on random features and actions of the published shape:
input 512 per slot, trunk 1024 (2 blocks), branches 1024 / 512, 48x48x24 + 24^3 grids, one
gripper logit, batch 64 x 8 slots, 68 M parameters.

Prints one tab-separated line: name, parameters, median seconds per step (the first step, with
its allocations, is not timed) and the process's peak RSS in MB (VmHWM), the columns
`trainer/examples/throughput.rs` prints first, second, third and seventh.

    python python/bench/train_torch.py [--dtype f32|bf16] [--steps 3] [--threads 2]
"""

import argparse
import statistics
import time

import numpy as np
import torch

import actionmap
from actionmap.torch import ActionMapHead

SHAPE = dict(in_dim=512, hidden=1024, blocks=2, trans_hidden=1024, rot_hidden=512,
             trans_grid=(48, 48, 24), rot_grid=(24, 24, 24))
BATCH, SLOTS, DIM = 64, 8, 7


def peak_rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dtype", choices=["f32", "bf16"], default="f32",
                   help="bf16: the forward pass and loss under torch.autocast(bfloat16)")
    p.add_argument("--steps", type=int, default=3, help="timed steps (after one untimed)")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(3)
    spec = actionmap.HeadSpec.create("xyz rpy g", [-1.0] * DIM, [1.0] * DIM, SLOTS,
                                     SHAPE["in_dim"], **{k: v for k, v in SHAPE.items()
                                                         if k != "in_dim"})
    model = ActionMapHead(spec)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=0.0, fused=True)
    rng = np.random.default_rng(2)
    features = torch.from_numpy(
        rng.standard_normal((BATCH, SLOTS, SHAPE["in_dim"])).astype(np.float32))
    actions = torch.from_numpy(rng.uniform(-1.0, 1.0, (BATCH, SLOTS, DIM)).astype(np.float32))
    times = []
    for i in range(a.steps + 1):
        start = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.dtype == "bf16"):
            out = model(features)
            loss = model.loss(out, actions).total
        loss.backward()
        opt.step()
        if i > 0:
            times.append(time.perf_counter() - start)
        if not torch.isfinite(loss):
            raise SystemExit(f"step {i}: loss {loss.item()} is not finite")
    params = sum(t.numel() for t in model.parameters())
    # Named by dtype, and by thread count where it is not the default two.
    name = f"torch {a.dtype}" + ("" if a.threads == 2 else f" {a.threads}t")
    print(f"{name}\t{params}\t{statistics.median(times):.4f}\t{peak_rss_mb():.0f}")


if __name__ == "__main__":
    main()
