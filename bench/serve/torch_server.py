"""The PyTorch peer of `trainer serve`: openpi's websocket policy protocol over a torch.nn.Module.

    python torch_server.py STATE_DICT.safetensors [--host 127.0.0.1] [--port 0] [--obs-key state]
                           [--threads N]

Loads `trainer export HEAD --format torch`'s state_dict (published names, the spec as JSON
metadata) into the head's `nn.Module`, and answers each observation as openpi's
`WebsocketPolicyServer` does (msgpack-numpy maps, metadata first, `server_timing`), with what a
PyTorch user would write: the forward pass under `torch.inference_mode()`, then for every slot
`torch.topk` soft-argmax decoding (circular means on periodic axes), the peak mass of the top-k
set, the normalized entropy from `logsumexp`, and the gripper's sigmoid. The reply has the same
keys, shapes and dtypes as the Rust server's. Prints `serving ... on ws://HOST:PORT` to stderr
once listening, as `trainer serve` does; SIGTERM / SIGINT stop it with status 0.
"""

import argparse
import asyncio
import functools
import json
import math
import signal
import sys
import time

import msgpack
import numpy as np
import torch
from safetensors.torch import load_file
from safetensors import safe_open
from torch import nn
from websockets.asyncio.server import serve


# openpi_client.msgpack_numpy, as openpi's server uses it.
def pack_array(obj):
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str,
                b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def unpack_array(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


Packer = functools.partial(msgpack.Packer, default=pack_array)
unpackb = functools.partial(msgpack.unpackb, object_hook=unpack_array)


class Block(nn.Module):
    """x + ReLU(Linear(LayerNorm(x)))."""

    def __init__(self, d):
        super().__init__()
        self.ffn = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.ReLU())

    def forward(self, x):
        return x + self.ffn(x)


class HeatmapHead(nn.Module):
    """The ActionMap heatmap head under its published state_dict names."""

    def __init__(self, spec):
        super().__init__()
        h, d = spec["in_dim"], spec["hidden"]
        self.chunk = spec["chunk"]
        self.per_slot = spec["input"] == "PerSlot"
        self.trunk = nn.Sequential(nn.LayerNorm(h), nn.Linear(h, d), nn.ReLU(),
                                   *[Block(d) for _ in range(spec["blocks"])])
        nt = bins(spec["trans_grid"])
        self.trans_head = nn.Sequential(nn.Linear(d, spec["trans_hidden"]), nn.ReLU(),
                                        nn.Linear(spec["trans_hidden"], nt))
        self.rot_head = None
        if spec.get("rot_grid"):
            nr = bins(spec["rot_grid"])
            self.rot_head = nn.Sequential(nn.Linear(d, spec["rot_hidden"]), nn.ReLU(),
                                          nn.Linear(spec["rot_hidden"], nr))
        self.grip_head = nn.Linear(d, spec["grip_bins"]) if spec["grip_bins"] else None
        if not self.per_slot:
            self.slot_embed = nn.Embedding(self.chunk, h)

    def forward(self, features):
        """features [H] (per observation) or [T, H] (per slot) -> logits [T, bins] per branch."""
        x = features if self.per_slot else features.unsqueeze(0) + self.slot_embed.weight
        x = self.trunk(x)
        rot = self.rot_head(x) if self.rot_head is not None else None
        grip = self.grip_head(x) if self.grip_head is not None else None
        return self.trans_head(x), rot, grip


def bins(grid):
    return math.prod(a["n"] for a in grid["axes"])


def axes_of(grid):
    return [(a["lo"], a["hi"], a["n"], a.get("periodic", False)) for a in grid["axes"]]


def decode(z, centers, axes, k, temperature):
    """Top-k soft-argmax of every row of z [T, bins] -> points [T, 3], with the top-k values."""
    values, idx = torch.topk(z, k, dim=-1)
    w = torch.softmax(values / temperature, dim=-1)
    c = centers[idx]  # [T, k, 3]
    points = []
    for a, (lo, hi, _, periodic) in enumerate(axes):
        ca = c[..., a]
        if periodic:
            theta = 2 * math.pi * ((ca - lo) / (hi - lo)) - math.pi
            mean = torch.atan2((w * torch.sin(theta)).sum(-1), (w * torch.cos(theta)).sum(-1))
            points.append(lo + (hi - lo) * ((mean + math.pi) / (2 * math.pi)))
        else:
            points.append((w * ca).sum(-1).clamp(lo, hi))
    return torch.stack(points, dim=-1), values


def confidence(z, values):
    """Peak mass of the top-k set and entropy / ln(bins) of the softmax of each row."""
    lse = torch.logsumexp(z, dim=-1, keepdim=True)
    p = torch.exp(z - lse)
    entropy = (lse.squeeze(-1) - (p * z).sum(-1)) / math.log(z.shape[-1])
    peak = torch.exp(values - lse).sum(-1).clamp(max=1.0)
    return peak, entropy.clamp(0.0, 1.0)


class Policy:
    def __init__(self, path, threads):
        torch.set_num_threads(threads)
        with safe_open(path, framework="pt") as f:
            self.spec = json.loads(f.metadata()["actionmap_spec"])
        state = load_file(path)
        self.trans_centers = state.pop("trans_centers")
        self.rot_centers = state.pop("rot_centers", None)
        self.model = HeatmapHead(self.spec).eval()
        self.model.load_state_dict(state, strict=True)
        s = self.spec
        self.dims = s["layout"]
        self.k, self.temperature = decoder_of(s["decoder"])
        self.trans_axes = axes_of(s["trans_grid"])
        self.rot_axes = axes_of(s["rot_grid"]) if s.get("rot_grid") else None
        self.norm = torch.tensor([[n["q01"], n["q99"]] for n in s["norm"]], dtype=torch.float32)
        self.open, self.close = s["gripper"]["open"], s["gripper"]["close"]
        h = s["in_dim"]
        self.features_shape = [s["chunk"], h] if self.model.per_slot else [h]

    def denormalize(self, u, dims):
        q01, q99 = self.norm[dims, 0], self.norm[dims, 1]
        span = q99 - q01
        return torch.where(span > 0, 0.5 * (u + 1.0) * span + q01, q01)

    @torch.inference_mode()
    def infer(self, features):
        x = torch.from_numpy(np.asarray(features, dtype=np.float32))
        lt, lr, lg = self.model(x)
        t = lt.shape[0]
        dims = self.dims
        actions = torch.zeros(t, dims["dim"])
        conf = {}
        p, values = decode(lt, self.trans_centers, self.trans_axes, self.k, self.temperature)
        actions[:, dims["trans"]] = self.denormalize(p, dims["trans"])
        peak, entropy = confidence(lt, values)
        conf["translation"] = {"peak_mass": peak.numpy(), "entropy": entropy.numpy()}
        if lr is not None:
            p, values = decode(lr, self.rot_centers, self.rot_axes, self.k, self.temperature)
            if dims.get("rot"):
                actions[:, dims["rot"]] = self.denormalize(p, dims["rot"])
            peak, entropy = confidence(lr, values)
            conf["rotation"] = {"peak_mass": peak.numpy(), "entropy": entropy.numpy()}
        if lg is not None and dims["grip"] is not None:
            if lg.shape[-1] == 1:
                closed, p_close = lg[:, 0] > 0, torch.sigmoid(lg[:, 0])
            else:
                closed, p_close = lg[:, 1] > lg[:, 0], torch.sigmoid(lg[:, 1] - lg[:, 0])
            actions[:, dims["grip"]] = torch.where(closed, self.close, self.open)
            conf["gripper"] = {"p_close": p_close.numpy()}
        return {"actions": actions.numpy(), "confidence": conf}


def decoder_of(decoder):
    """k and temperature of the spec's decoder (serde's `{"TopK": {...}}`)."""
    if "TopK" not in decoder:
        sys.exit(f"the PyTorch peer decodes top-k soft-argmax only, not {decoder}")
    return int(decoder["TopK"]["k"]), float(decoder["TopK"]["temperature"])


async def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("state_dict")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--obs-key", default="features")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    a = ap.parse_args()
    policy = Policy(a.state_dict, a.threads)
    policy.infer(np.zeros(policy.features_shape, dtype=np.float32))  # warm up
    metadata = {"server": "torch-peer", "head": "heatmap", "action_dim": policy.dims["dim"],
                "action_horizon": policy.spec["chunk"], "obs_key": a.obs_key,
                "features_shape": policy.features_shape,
                "decoder": f"topk:{policy.k}:{policy.temperature}", "torch": torch.__version__}

    async def handler(ws):
        packer = Packer()
        await ws.send(packer.pack(metadata))
        prev_total = None
        async for message in ws:
            start = time.monotonic()
            obs = unpackb(message)
            t0 = time.monotonic()
            reply = policy.infer(obs[a.obs_key])
            reply["server_timing"] = {"infer_ms": (time.monotonic() - t0) * 1e3}
            if prev_total is not None:
                reply["server_timing"]["prev_total_ms"] = prev_total * 1e3
            await ws.send(packer.pack(reply))
            prev_total = time.monotonic() - start

    stop = asyncio.get_running_loop().create_future()
    for sig in (signal.SIGTERM, signal.SIGINT):
        asyncio.get_running_loop().add_signal_handler(sig, stop.set_result, None)
    async with serve(handler, a.host, a.port, compression=None, max_size=None) as server:
        port = server.sockets[0].getsockname()[1]
        print(f"serving {a.state_dict} (torch {torch.__version__}, {a.threads} threads) "
              f"on ws://{a.host}:{port}", file=sys.stderr, flush=True)
        await stop


if __name__ == "__main__":
    asyncio.run(main())
