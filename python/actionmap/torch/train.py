"""Trains the head module on a features file with torch.distributed (DDP), one process per GPU or
CPU worker, with `trainer fit`'s recipe flags, and writes a weights file the core loads:

    torchrun --nproc-per-node 8 -m actionmap.torch.train features.safetensors -o head.amap
    python -m actionmap.torch.train features.safetensors -o head.amap    # one process

The recipe is `trainer fit`'s own, read from the trainer through the native module: the presets
and flags (`FitConfig`), the split (whole episodes held out per task), the head spec (layout,
exact q01/q99 of the training split), the batch order (`Sampler`), the learning-rate schedule,
the validation loss and MAE, and the budget rule (`Stopping`: `--patience` validations without
improvement of `--metric` stop the run and the best weights are kept).

`--batch` is the global batch (samples per step, split evenly over the ranks; each sample gives
T chunk slots); gradients are averaged by DDP, so a step is the step of one process on the
whole batch. Backend `nccl` when CUDA is available, else `gloo`. Every rank draws the same
batch order and takes its share; validation is shared out over the ranks the same way.
`--checkpoint-every N` writes `HEAD.ckpt.pt` (parameters, AdamW moments, sampler state, loss
curve, the budget rule's state) atomically from rank 0; `--resume` continues from it bit for
bit. `--save-at` snapshots are `HEAD.stepN.amap`, `--summary` is `trainer fit --summary`'s JSON.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from .. import _native
from .._native import ActionMapError, FitConfig, Sampler, Stopping
from ..features import FeaturesFile
from . import head_for

# `trainer fit`'s recipe flags whose value, when given, overrides the preset's (FitConfig's names).
RECIPE = ["head", "steps", "batch", "lr", "lr_end", "schedule", "warmup", "weight_decay",
          "trans_grid", "rot_grid", "sigma", "pad", "hidden", "blocks", "trans_hidden",
          "rot_hidden", "standardize", "fraction", "val_fraction", "seed", "layout", "gripper", "eval_every",
          "quiet", "checkpoint_every", "resume", "patience", "metric", "save_at"]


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


def bool_arg(s: str) -> bool:
    if s not in ("true", "false"):
        raise argparse.ArgumentTypeError(f"{s!r}: expected true or false")
    return s == "true"


def steps_arg(s: str) -> list[int]:
    try:
        return [int(p) for p in s.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"steps {s!r}: expected a list like 1000,3000") from None


def parser() -> argparse.ArgumentParser:
    presets = "; ".join(f"{name}: {about}" for name, about in _native.PRESETS)
    p = argparse.ArgumentParser(prog="python -m actionmap.torch.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("features", type=Path, help="features file (safetensors)")
    p.add_argument("-o", "--output", type=Path, default=Path("actionmap-head.amap"),
                   help="output weights file")
    p.add_argument("--head", choices=["heatmap", "l1"], default="heatmap")
    p.add_argument("--preset", choices=[name for name, _ in _native.PRESETS], default="cpu",
                   help=f"size and recipe preset; the flags below override it ({presets})")
    for name, kind in [("steps", int), ("batch", int), ("lr", float), ("lr-end", float),
                       ("warmup", int), ("weight-decay", float), ("sigma", float), ("pad", float),
                       ("hidden", int), ("blocks", int), ("trans-hidden", int), ("rot-hidden", int)]:
        p.add_argument(f"--{name}", type=kind)
    p.add_argument("--schedule", choices=["constant", "cosine"])
    p.add_argument("--trans-grid", type=grid_arg, help="translation grid, e.g. 48x48x24")
    p.add_argument("--rot-grid", type=grid_arg, help="rotation grid, e.g. 24x24x24")
    p.add_argument("--standardize", type=bool_arg, nargs="?", const=True,
                   help="standardize each feature dimension inside the head by the training "
                        "split's mean and std (`--standardize false` turns the metaworld preset's off)")
    p.add_argument("--fraction", type=float, help="stratified per-task fraction of the training episodes to keep (default 1)")
    p.add_argument("--val-fraction", type=float, help="fraction of each task's episodes held out for validation (default 0.1; the metaworld preset 0.04)")
    p.add_argument("--seed", type=int, help="seed of the split, initialization and batch order (default 0)")
    p.add_argument("--threads", type=int, help="torch and validation threads per process")
    p.add_argument("--precision", choices=["f32", "bf16"], default="f32",
                   help="bf16: the forward pass and loss under torch.autocast(bfloat16), "
                        "trainer fit --precision bf16's arithmetic in PyTorch")
    p.add_argument("--layout", help='action layout, e.g. "xyz rpy g" (default: metadata, else from D)')
    p.add_argument("--gripper", type=gripper_arg, help="OPEN,CLOSE command values (default: metadata, else -1,1)")
    p.add_argument("--eval-every", type=int, help="validate every N steps (default 100; the metaworld preset 500)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--checkpoint-every", type=int, default=500,
                   help="write HEAD.ckpt.pt every N steps, atomically; 0 disables (default 500)")
    p.add_argument("--resume", action="store_true", help="resume from HEAD.ckpt.pt if it exists")
    p.add_argument("--patience", type=int,
                   help="the budget rule: stop once the validation metric has not improved for N "
                        "validations and keep the best weights (default 0: all --steps, the last "
                        "weights; the metaworld preset 6)")
    p.add_argument("--metric", choices=["mae", "loss"], default="mae",
                   help="the validation metric --patience watches (default mae)")
    p.add_argument("--save-at", type=steps_arg,
                   help="also write the weights after these steps (multiples of --eval-every), "
                        "e.g. 1000,3000: HEAD.step1000.amap ...")
    p.add_argument("--summary", type=Path,
                   help="write the fit's summary as JSON: kept step and why, every validation, "
                        "the split's episodes")
    p.add_argument("--backend", choices=["nccl", "gloo"], help="default: nccl with CUDA, else gloo")
    p.add_argument("--rank-params", type=Path,
                   help="also write each rank's last parameters to DIR/rank{R}.npy (for checks)")
    return p


def config(a: argparse.Namespace) -> FitConfig:
    """The trainer's configuration for the flags: the preset, then every flag given."""
    given = {k: getattr(a, k) for k in RECIPE}
    return FitConfig(a.preset, **given, snapshot=str(a.output))


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def validate(data: FeaturesFile, spec, params: np.ndarray, samples: np.ndarray, batch: int,
             device, rank: int, world: int) -> tuple[float, float]:
    """`trainer fit`'s validation (mean loss, spatial MAE): each rank takes its share of
    `samples`, the row-weighted means are combined. One rank gives the trainer's numbers."""
    mine = samples[rank::world]
    loss, mae = data.native.validate(spec, params, mine.tolist(), batch) if len(mine) else (0.0, 0.0)
    if world == 1:
        return loss, mae
    total = torch.tensor([loss * len(mine), mae * len(mine), len(mine)], dtype=torch.float64,
                         device=device)
    dist.all_reduce(total)
    # Every rank must take the budget rule's decision on the same bits.
    dist.broadcast(total, 0)
    n = float(total[2]) or 1.0
    return float(total[0]) / n, float(total[1]) / n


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
        # The validation's thread pool (rayon) reads this when it first starts.
        os.environ["RAYON_NUM_THREADS"] = str(a.threads)
    if world > 1:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend, timeout=datetime.timedelta(minutes=10))
    try:
        code = train(a, rank, world, device)
        if world > 1:
            # Rank 1 is done long before rank 0 has written the weights; tearing its gloo
            # threads down while rank 0 still talked to the group aborted it now and then.
            dist.barrier()
        return code
    except ActionMapError as e:
        print(f"actionmap.torch.train: {e}", file=sys.stderr)
        return 1
    finally:
        if world > 1:
            # The DDP wrapper sits in reference cycles: left to the interpreter's exit, its
            # gloo threads outlived the process group and the rank aborted ("terminate called
            # without an active exception"). Free it while the group is still there.
            gc.collect()
            dist.destroy_process_group()


def train(a: argparse.Namespace, rank: int, world: int, device: torch.device) -> int:
    cfg = config(a)
    if cfg.batch % world:
        raise ActionMapError(f"--batch {cfg.batch} must be a multiple of the {world} ranks")
    data = FeaturesFile(a.features)
    train_idx, val_idx = data.native.split(cfg)
    if len(train_idx) == 0:
        raise ActionMapError(f"{data.path}: no training samples after the split")
    spec = data.native.build_spec(cfg, train_idx.tolist())
    # `trainer fit`'s initial weights for the seed: the same starting point, not torch's draw.
    module = head_for(spec)
    module.load_params(data.native.init_params(cfg, spec, train_idx.tolist()))
    module = module.to(device)
    opt = torch.optim.AdamW(module.parameters(), lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8,
                            weight_decay=cfg.weight_decay)
    sampler, stopping = Sampler(train_idx, cfg.seed), Stopping()
    ckpt = a.output.with_name(a.output.name + ".ckpt.pt")  # beside `trainer fit`'s HEAD.ckpt
    first, curve = 0, []
    if cfg.resume and ckpt.exists():
        st = torch.load(ckpt, map_location=device, weights_only=False)
        if st["spec"] != spec.to_json() or not Sampler.from_state(**st["sampler"]).draws_from(train_idx):
            raise ActionMapError(f"{ckpt}: checkpoint was written for another head or data set; "
                                 "remove it or drop --resume")
        module.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        sampler, stopping = Sampler.from_state(**st["sampler"]), Stopping.from_state(**st["stopping"])
        first, curve = st["step"], st["curve"]
    model = DistributedDataParallel(module) if world > 1 else module
    per_rank = cfg.batch // world
    save_at, snapshots = cfg.save_at, []
    start, done = time.time(), first
    for step in range(first, cfg.steps):
        if not cfg.trains(stopping, step):
            break
        idx = sampler.next(cfg.batch)
        mine = idx[rank * per_rank:(rank + 1) * per_rank] if len(idx) == cfg.batch else idx[rank::world]
        x = data.features(mine).to(device)
        acts = data.actions(mine).to(device)
        for g in opt.param_groups:
            g["lr"] = cfg.learning_rate(step)
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=a.precision == "bf16"):
            terms = module.loss(model(x), acts)
        if not torch.isfinite(terms.total):
            raise ActionMapError(f"step {step + 1}: the loss is {float(terms.total)} (the run diverged: try a lower --lr)")
        terms.total.backward()
        opt.step()
        loss = terms.total.detach().clone()
        if world > 1:
            dist.all_reduce(loss)
            loss /= world
        done = step + 1
        val = None
        if len(val_idx) and cfg.validates_after(done):
            params = module.flat_params()
            val, mae = validate(data, spec, params, val_idx, cfg.batch, device, rank, world)
            if cfg.is_rule_step(done) and not stopping.stopped:
                # Only rank 0 writes the result, so only it keeps the best weights.
                stopping.observe(cfg, done, val, mae, params if rank == 0 else None)
        if done in save_at and rank == 0:
            path = Path(_native.snapshot_path(a.output, done))
            _native.Head(spec, module.flat_params()).save(path)
            snapshots.append((done, path))
        curve.append((done, float(loss), val))
        if rank == 0 and not cfg.quiet:
            rate = (done - first) / max(time.time() - start, 1e-9)
            extra = f" val {val:.4f}" if val is not None else ""
            print(f"step {done}/{cfg.steps} loss {float(loss):.4f}{extra} | {rate:.1f} steps/s", flush=True)
        if cfg.checkpoint_every and done % cfg.checkpoint_every == 0 and rank == 0:
            save_atomic({"spec": spec.to_json(), "model": module.state_dict(), "optimizer": opt.state_dict(),
                         "sampler": sampler.state(), "stopping": stopping.state(), "step": done,
                         "curve": curve}, ckpt)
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
        kept = cfg.kept(stopping, done)
        params = cfg.kept_params(stopping, params)
        _native.Head(spec, params).save(a.output)
        print(f"wrote {a.output} ({len(params)} parameters, {len(train_idx)} train / {len(val_idx)} val "
              f"samples, {world} rank{'s' if world > 1 else ''})", file=sys.stderr)
        print(f"kept step {kept[0]} of {done}: {kept[1]}", file=sys.stderr)
        if a.summary is not None:
            data.native.write_summary(a.summary, train_idx.tolist(), val_idx.tolist(), done, kept,
                                      stopping, snapshots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
