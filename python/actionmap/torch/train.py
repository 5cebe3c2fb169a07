"""Trains the head module on a features file with torch.distributed (DDP), one process per GPU or
CPU worker, with `trainer fit`'s recipe flags, and writes a weights file the core loads:

    torchrun --nproc-per-node 8 -m actionmap.torch.train features.safetensors -o head.amap
    python -m actionmap.torch.train features.safetensors -o head.amap    # one process

`--batch` is the global batch (samples per step, split evenly over the ranks; each sample gives
T chunk slots); gradients are averaged by DDP, so a step is the step of one process on the
whole batch. Backend `nccl` when CUDA is available, else `gloo`. Every rank draws the same
seeded sample order and takes its share. `--checkpoint-every N` writes `HEAD.ckpt.pt`
(parameters, AdamW moments, sampler state, loss curve) atomically from rank 0; `--resume`
continues from it. q01/q99 are exact quantiles of the training split (the core's), the split
holds out whole episodes per task, and the weights file is written by the core's format code.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from .. import _native
from .._native import ActionMapError, HeadSpec
from ..features import FeaturesFile
from . import head_for

# `trainer fit --preset`: what each preset changes from DEFAULTS.
PRESETS = {
    "cpu": dict(hidden=512, trans_hidden=256, rot_hidden=128),
    "oft": dict(hidden=4096, trans_hidden=1024, rot_hidden=512, batch=64),
    "pi05": dict(hidden=1024, trans_hidden=1024, rot_hidden=512, trans_grid=[64, 64, 64],
                 rot_grid=[48, 48, 48], sigma=0.15, schedule="cosine", lr=5e-5, lr_end=3e-5,
                 warmup=1000),
}
DEFAULTS = dict(steps=300, batch=32, lr=5e-4, lr_end=None, schedule="constant", warmup=0,
                weight_decay=0.0, trans_grid=[48, 48, 24], rot_grid=[24, 24, 24], sigma=0.1,
                hidden=512, blocks=2, trans_hidden=256, rot_hidden=128)


def grid_arg(s: str) -> list[int]:
    parts = s.split("x")
    if len(parts) != 3 or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
        raise argparse.ArgumentTypeError(f"grid {s!r}: expected three positive sizes like 48x48x24")
    return [int(p) for p in parts]


def gripper_arg(s: str) -> tuple[float, float]:
    try:
        a, b = (float(p) for p in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"gripper {s!r}: expected OPEN,CLOSE like -1,1") from None
    return a, b


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m actionmap.torch.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("features", type=Path, help="features file (safetensors)")
    p.add_argument("-o", "--output", type=Path, default=Path("actionmap-head.amap"))
    p.add_argument("--head", choices=["heatmap", "l1"], default="heatmap")
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    for name, kind in [("steps", int), ("batch", int), ("lr", float), ("lr-end", float),
                       ("warmup", int), ("weight-decay", float), ("sigma", float), ("pad", float),
                       ("hidden", int), ("blocks", int), ("trans-hidden", int), ("rot-hidden", int)]:
        p.add_argument(f"--{name}", type=kind)
    p.add_argument("--schedule", choices=["constant", "cosine"])
    p.add_argument("--trans-grid", type=grid_arg)
    p.add_argument("--rot-grid", type=grid_arg)
    p.add_argument("--fraction", type=float, default=1.0)
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help="torch intra-op threads per process")
    p.add_argument("--layout", help='action layout, e.g. "xyz rpy g"')
    p.add_argument("--gripper", type=gripper_arg, help="OPEN,CLOSE command values")
    p.add_argument("--eval-every", type=int, default=100)
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--backend", choices=["nccl", "gloo"], help="default: nccl with CUDA, else gloo")
    p.add_argument("--rank-params", type=Path,
                   help="also write each rank's final parameters to DIR/rank{R}.npy (for checks)")
    return p


def recipe(a: argparse.Namespace) -> dict:
    """The recipe: the defaults, then the preset, then explicit flags (as `trainer fit`)."""
    r = dict(DEFAULTS)
    r.update(PRESETS[a.preset])
    for k in DEFAULTS:
        v = getattr(a, k, None)
        if v is not None:
            r[k] = v
    if r["lr_end"] is None or (a.lr is not None and a.lr_end is None and r["schedule"] == "constant"):
        r["lr_end"] = r["lr"]
    if r["batch"] < 1 or r["steps"] < 0:
        raise ActionMapError("batch must be at least 1 and steps at least 0")
    return r


def learning_rate(schedule: str, lr: float, lr_end: float, warmup: int, step: int, steps: int) -> float:
    """`trainer fit`'s schedule: linear warm-up, then constant or cosine from lr to lr_end."""
    if step < warmup:
        return lr * (step + 1) / warmup
    if schedule == "constant":
        return lr
    span = max(steps - warmup, 1)
    t = min((step - warmup) / span, 1.0)
    return lr_end + 0.5 * (lr - lr_end) * (1.0 + math.cos(math.pi * t))


def split(task: np.ndarray, episode: np.ndarray, val_fraction: float, fraction: float, seed: int):
    """Per task, holds out `val_fraction` of the episodes for validation (never all), then keeps
    `fraction` of the rest (at least one): validation never shares an episode with training."""
    rng = np.random.default_rng(seed)
    train_eps, val_eps = set(), set()
    for t in np.unique(task):
        eps = np.unique(episode[task == t])
        rng.shuffle(eps)
        n_val = min(round(len(eps) * val_fraction), len(eps) - 1) if len(eps) > 1 else 0
        rest = eps[n_val:]
        keep = min(max(math.ceil(len(rest) * fraction), 1), len(rest))
        val_eps.update((int(t), int(e)) for e in eps[:n_val])
        train_eps.update((int(t), int(e)) for e in rest[:keep])
    pairs = list(zip(task.tolist(), episode.tolist()))
    train = np.array([i for i, p in enumerate(pairs) if p in train_eps], np.int64)
    val = np.array([i for i, p in enumerate(pairs) if p in val_eps], np.int64)
    return train, val


def layout_of(data: FeaturesFile, explicit: str | None) -> str:
    layout = explicit or data.metadata.get("layout")
    if layout is None:
        layout = {7: "xyz rpy g", 4: "xyz g", 3: "xyz", 6: "xyz rpy"}.get(data.d)
        if layout is None:
            raise ActionMapError(f"{data.path}: cannot infer an action layout for D = {data.d}; pass --layout")
    return layout


def build_spec(data: FeaturesFile, a: argparse.Namespace, r: dict, train: np.ndarray) -> HeadSpec:
    """The head spec for `data`, with q01/q99 from the training samples (as `trainer fit`)."""
    meta = data.metadata
    gripper = a.gripper or (float(meta.get("gripper_open", -1.0)), float(meta.get("gripper_close", 1.0)))
    q01, q99 = _native.quantiles(data.actions(train).reshape(-1, data.d).numpy())
    return HeadSpec.create(
        layout_of(data, a.layout), q01, q99, data.t, data.h, kind=a.head,
        trans_grid=r["trans_grid"], rot_grid=r["rot_grid"], sigma=r["sigma"], pad=a.pad,
        gripper=gripper, per_observation=not data.per_slot, hidden=r["hidden"],
        blocks=r["blocks"], trans_hidden=r["trans_hidden"], rot_hidden=r["rot_hidden"],
    )


class Sampler:
    """The shuffled sample order every rank draws identically (reshuffled at each epoch)."""

    def __init__(self, samples: np.ndarray, seed: int):
        self.samples = samples
        self.rng = np.random.default_rng(seed ^ 0x5EEDBA7C)
        self.order = samples.copy()
        self.cursor = len(samples)

    def next(self, n: int) -> np.ndarray:
        out = []
        while len(out) < min(n, len(self.samples)):
            if self.cursor == len(self.order):
                self.rng.shuffle(self.order)
                self.cursor = 0
            out.append(self.order[self.cursor])
            self.cursor += 1
        return np.array(out, np.int64)

    def state(self) -> dict:
        return {"order": self.order, "cursor": self.cursor, "rng": self.rng.bit_generator.state}

    def restore(self, s: dict) -> None:
        self.order, self.cursor = s["order"], s["cursor"]
        self.rng.bit_generator.state = s["rng"]


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def mean_loss(model, data: FeaturesFile, samples: np.ndarray, batch: int, device, rank: int, world: int) -> float:
    """Mean loss over `samples`, each rank taking its share, summed over ranks."""
    total = torch.zeros(2, dtype=torch.float64, device=device)
    mine = samples[rank::world]
    with torch.no_grad():
        for start in range(0, len(mine), batch):
            idx = mine[start:start + batch]
            x = data.features(idx).to(device)
            acts = data.actions(idx).to(device)
            terms = model.loss(model(x), acts)
            rows = len(idx) * data.t
            total += torch.tensor([float(terms.total) * rows, rows], dtype=torch.float64, device=device)
    if world > 1:
        dist.all_reduce(total)
    return float(total[0] / total[1].clamp(min=1))


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available()
    backend = a.backend or ("nccl" if cuda else "gloo")
    device = torch.device(f"cuda:{local}") if backend == "nccl" else torch.device("cpu")
    if a.threads:
        torch.set_num_threads(a.threads)
    if world > 1:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend, timeout=datetime.timedelta(minutes=10))
    try:
        return train(a, rank, world, device)
    except ActionMapError as e:
        print(f"actionmap.torch.train: {e}", file=sys.stderr)
        return 1
    finally:
        if world > 1:
            dist.destroy_process_group()


def train(a: argparse.Namespace, rank: int, world: int, device: torch.device) -> int:
    r = recipe(a)
    if r["batch"] % world:
        raise ActionMapError(f"--batch {r['batch']} must be a multiple of the {world} ranks")
    data = FeaturesFile(a.features)
    train_idx, val_idx = split(data.task, data.episode, a.val_fraction, a.fraction, a.seed)
    if len(train_idx) == 0:
        raise ActionMapError(f"{data.path}: no training samples after the split")
    spec = build_spec(data, a, r, train_idx)
    torch.manual_seed(a.seed)
    module = head_for(spec).to(device)
    opt = torch.optim.AdamW(module.parameters(), lr=r["lr"], betas=(0.9, 0.999), eps=1e-8,
                            weight_decay=r["weight_decay"])
    sampler = Sampler(train_idx, a.seed)
    ckpt = a.output.with_name(a.output.name + ".ckpt.pt")  # beside `trainer fit`'s HEAD.ckpt
    first, curve = 0, []
    if a.resume and ckpt.exists():
        st = torch.load(ckpt, map_location=device, weights_only=False)
        if st["spec"] != spec.to_json():
            raise ActionMapError(f"{ckpt}: checkpoint was written for another head or data set")
        module.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        sampler.restore(st["sampler"])
        first, curve = st["step"], st["curve"]
    model = DistributedDataParallel(module) if world > 1 else module
    per_rank = r["batch"] // world
    start = time.time()
    for step in range(first, r["steps"]):
        idx = sampler.next(r["batch"])
        mine = idx[rank * per_rank:(rank + 1) * per_rank] if len(idx) == r["batch"] else idx[rank::world]
        x = data.features(mine).to(device)
        acts = data.actions(mine).to(device)
        for g in opt.param_groups:
            g["lr"] = learning_rate(r["schedule"], r["lr"], r["lr_end"], r["warmup"], step, r["steps"])
        opt.zero_grad(set_to_none=True)
        terms = module.loss(model(x), acts)
        if not torch.isfinite(terms.total):
            raise ActionMapError(f"step {step + 1}: the loss is {float(terms.total)} (the run diverged: try a lower --lr)")
        terms.total.backward()
        opt.step()
        loss = terms.total.detach().clone()
        if world > 1:
            dist.all_reduce(loss)
            loss /= world
        last = step + 1 == r["steps"]
        val = None
        if len(val_idx) and (last or (a.eval_every and (step + 1) % a.eval_every == 0)):
            val = mean_loss(module, data, val_idx, per_rank, device, rank, world)
        curve.append((step + 1, float(loss), val))
        if rank == 0 and not a.quiet:
            rate = (step + 1 - first) / max(time.time() - start, 1e-9)
            extra = f" val {val:.4f}" if val is not None else ""
            print(f"step {step + 1}/{r['steps']} loss {float(loss):.4f}{extra} | {rate:.1f} steps/s", flush=True)
        if a.checkpoint_every and (step + 1) % a.checkpoint_every == 0 and rank == 0:
            save_atomic({"spec": spec.to_json(), "model": module.state_dict(), "optimizer": opt.state_dict(),
                         "sampler": sampler.state(), "step": step + 1, "curve": curve}, ckpt)
    params = module.flat_params()
    if world > 1:
        # DDP keeps the replicas equal; a rank that drifted would silently corrupt the result.
        ref = torch.from_numpy(params.copy())
        dist.broadcast(ref, 0)
        diff = float((ref - torch.from_numpy(params)).abs().max()) if len(params) else 0.0
        worst = torch.tensor([diff])
        dist.all_reduce(worst, op=dist.ReduceOp.MAX)
        if float(worst) != 0.0:
            raise ActionMapError(f"the ranks' parameters differ by up to {float(worst)}")
    if a.rank_params is not None:
        a.rank_params.mkdir(parents=True, exist_ok=True)
        np.save(a.rank_params / f"rank{rank}.npy", params)
    if rank == 0:
        _native.Head(spec, params).save(a.output)
        print(f"wrote {a.output} ({len(params)} parameters, {len(train_idx)} train / {len(val_idx)} val "
              f"samples, {world} rank{'s' if world > 1 else ''})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
