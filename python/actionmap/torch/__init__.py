"""The ActionMap head as a PyTorch module, its loss, and decoding through the Rust core.

`ActionMapHead` has exactly the published `state_dict` names (`trunk.0` LayerNorm, `trunk.1`
Linear, `trunk.3.ffn.0` / `trunk.3.ffn.1` for the first residual block, `trans_head.0` /
`trans_head.2`, `rot_head.0` / `rot_head.2`, `grip_head`, the `trans_centers` / `rot_centers`
buffers; `input_norm.weight` / `input_norm.bias`, the fixed standardization of a head with
`spec.input_norm`, are buffers too), so `trainer export` output loads with
`load_state_dict(strict=True)` and a fine-tuned module goes back through `save_weights` or
`trainer import` unchanged. `L1RegressionHead` is OpenVLA-OFT's L1 head under OFT's names
(`model.fc1`, ...), the trainer's `--head l1`.

The loss is the paper's: soft cross-entropy per heatmap branch against the Gaussian-blob target
plus BCE on the gripper logit, each a mean over the chunk slots. The target is never dense:
the core computes its three normalized 1-D factors (`HeadSpec.targets`), and
`sum_b q(b) z(b)` is a contraction of the logits with them.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .. import _native
from .._native import ActionMapError, Head, HeadSpec

SPEC_KEY = "actionmap_spec"
"""Metadata key of `trainer export` files holding the head's spec as JSON."""


class HeadOutput(NamedTuple):
    """Logits of a forward pass, `[..., T, bins]` per branch (None where the head has none)."""

    trans: torch.Tensor
    rot: torch.Tensor | None
    grip: torch.Tensor | None


class LossTerms(NamedTuple):
    """The loss and its terms, each a mean over the batch's chunk slots."""

    total: torch.Tensor
    trans: torch.Tensor
    rot: torch.Tensor
    grip: torch.Tensor


class ResidualBlock(nn.Module):
    """`x + ReLU(Linear(LayerNorm(x)))`, the trunk's pre-norm residual block."""

    def __init__(self, width: int):
        super().__init__()
        self.ffn = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.ffn(x)


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A CPU float32 numpy view of `t` (no copy when it already is one)."""
    return t.detach().to("cpu", torch.float32).contiguous().numpy()


def spec_of(source) -> HeadSpec:
    """The spec of a `HeadSpec`, a weights file, or a `trainer export` safetensors file."""
    if isinstance(source, HeadSpec):
        return source
    path = Path(source)
    if path.suffix == ".safetensors":
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        if SPEC_KEY not in meta:
            raise ActionMapError(
                f"{path}: no `{SPEC_KEY}` metadata (a foreign state_dict?): pass the spec"
            )
        return HeadSpec.from_json(meta[SPEC_KEY])
    return Head.load(path).spec


class InputNorm(nn.Module):
    """The core's input standardization `x * weight + bias` per feature dimension (`weight` =
    1 / std, `bias` = -mean / std of the training features): buffers, fixed at training."""

    def __init__(self, width: int):
        super().__init__()
        self.register_buffer("weight", torch.ones(width))
        self.register_buffer("bias", torch.zeros(width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.weight + self.bias


class _Head(nn.Module):
    """What both heads share: the spec, construction from files, weights-file output."""

    spec: HeadSpec

    def _add_inputs(self) -> None:
        """The layers before the trunk: a standardizing head's fixed input affine
        (`input_norm`), a per-observation head's learned per-slot embedding (`slot_embed.weight`,
        N(0, 0.02))."""
        if self.spec.input_norm:
            self.input_norm = InputNorm(self.spec.in_dim)
        if self.spec.per_observation:
            self.slot_embed = nn.Embedding(self.spec.chunk, self.spec.in_dim)
            nn.init.normal_(self.slot_embed.weight, std=0.02)

    def _inputs(self, features: torch.Tensor) -> torch.Tensor:
        """The trunk's input rows `[..., T, H]`, the shape checked (standardized, slot embedding
        added)."""
        want = tuple(self.spec.feature_shape)
        if tuple(features.shape[-len(want):]) != want:
            raise ActionMapError(
                f"features: shape {tuple(features.shape)} must end in {want} "
                "((T, H) per slot or (H,) per observation)"
            )
        if self.spec.input_norm:
            features = self.input_norm(features)
        if self.spec.per_observation:
            return features.unsqueeze(-2) + self.slot_embed.weight
        return features

    @classmethod
    def from_weights(cls, path) -> "_Head":
        """The head of a weights file (`.amap`)."""
        native = Head.load(path)
        module = cls(native.spec)
        module.load_params(native.params_array)
        return module

    def load_params(self, params: np.ndarray) -> None:
        """Sets the parameters from a flat float32 vector in `HeadSpec.tensors()` order (a
        weights file's payload, `FeaturesFile.native.init_params`), checked against the spec by the core."""
        state = {k: torch.from_numpy(v) for k, v in Head(self.spec, params).state_dict().items()}
        # The bin-center buffers come from the spec, which the module already holds.
        state.update({k: v for k, v in self.state_dict().items() if k.endswith("_centers")})
        self.load_state_dict(state, strict=True)

    @classmethod
    def from_state_dict(cls, source, spec: HeadSpec | None = None) -> "_Head":
        """The head of a `trainer export` safetensors file (its spec from the metadata unless
        given) or of a `state_dict` with its spec."""
        if isinstance(source, dict):
            if spec is None:
                raise ActionMapError("a state_dict needs its HeadSpec")
            state = source
        else:
            from safetensors.torch import load_file

            spec = spec or spec_of(source)
            state = load_file(str(source))
        module = cls(spec)
        module.load_state_dict(state, strict=True)
        return module

    def flat_params(self) -> np.ndarray:
        """The parameters in `HeadSpec.tensors()` order, float32: the weights file payload."""
        state = self.state_dict()
        parts = []
        for name, shape, _ in self.spec.tensors():
            t = state[name]
            if tuple(t.shape) != tuple(shape):
                raise ActionMapError(f"{name}: shape {tuple(t.shape)}, the spec says {shape}")
            parts.append(_numpy(t).reshape(-1))
        return np.concatenate(parts) if parts else np.zeros(0, np.float32)

    def native(self) -> Head:
        """The core's head with this module's current parameters."""
        return Head(self.spec, self.flat_params())

    def save_weights(self, path) -> None:
        """Writes a weights file the core, `trainer` and the controller load (atomic)."""
        self.native().save(path)


class ActionMapHead(_Head):
    """The voxel heatmap head: trunk, translation / rotation branches, gripper logit."""

    def __init__(self, spec: HeadSpec):
        super().__init__()
        if spec.kind != "heatmap":
            raise ActionMapError(f"an ActionMapHead needs a heatmap spec, got {spec.kind!r}")
        self.spec = spec
        h, d = spec.in_dim, spec.hidden
        self._add_inputs()
        self.trunk = nn.Sequential(
            nn.LayerNorm(h),
            nn.Linear(h, d),
            nn.ReLU(),
            *[ResidualBlock(d) for _ in range(spec.blocks)],
        )
        self.trans_head = nn.Sequential(
            nn.Linear(d, spec.trans_hidden), nn.ReLU(), nn.Linear(spec.trans_hidden, spec.trans_bins)
        )
        self.register_buffer("trans_centers", torch.from_numpy(spec.trans_grid.centers()))
        if spec.rot_grid is not None:
            self.rot_head = nn.Sequential(
                nn.Linear(d, spec.rot_hidden), nn.ReLU(), nn.Linear(spec.rot_hidden, spec.rot_bins)
            )
            self.register_buffer("rot_centers", torch.from_numpy(spec.rot_grid.centers()))
        if spec.grip_bins:
            self.grip_head = nn.Linear(d, spec.grip_bins)

    def forward(self, features: torch.Tensor) -> HeadOutput:
        """Logits for features `[..., T, H]` (per slot) or `[..., H]` (per observation)."""
        s = self.spec
        out = self.trunk(self._inputs(features))
        rot = self.rot_head(out) if s.rot_grid is not None else None
        grip = self.grip_head(out) if s.grip_bins else None
        return HeadOutput(self.trans_head(out), rot, grip)

    def loss(self, out: HeadOutput, actions: torch.Tensor) -> LossTerms:
        """The training loss of `out` against robot-unit actions `[..., T, D]`."""
        return heatmap_loss(self.spec, out, actions)

    def decode(self, out: HeadOutput, decoder: str | None = None) -> np.ndarray:
        """Actions `[..., T, D]` in robot units, decoded by the Rust core (default decoder: the
        spec's)."""
        rot = None if out.rot is None else _numpy(out.rot)
        grip = None if out.grip is None else _numpy(out.grip)
        return self.spec.decode(_numpy(out.trans), rot, grip, decoder)

    @torch.no_grad()
    def predict(self, features: torch.Tensor, decoder: str | None = None) -> np.ndarray:
        """Forward pass and decoding: actions `[..., T, D]` in robot units."""
        return self.decode(self(features), decoder)


class _MLPResNet(nn.Module):
    """OpenVLA-OFT's `MLPResNet` (its L1 head's `model`)."""

    def __init__(self, spec: HeadSpec):
        super().__init__()
        h, d = spec.in_dim, spec.hidden
        self.layer_norm1 = nn.LayerNorm(h)
        self.fc1 = nn.Linear(h, d)
        self.relu = nn.ReLU()
        self.mlp_resnet_blocks = nn.ModuleList([ResidualBlock(d) for _ in range(spec.blocks)])
        self.layer_norm2 = nn.LayerNorm(d)
        self.fc2 = nn.Linear(d, spec.dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.fc1(self.layer_norm1(x)))
        for block in self.mlp_resnet_blocks:
            x = block(x)
        return self.fc2(self.layer_norm2(x))


class L1RegressionHead(_Head):
    """OpenVLA-OFT's L1 regression head (`trainer fit --head l1`): normalized actions."""

    def __init__(self, spec: HeadSpec):
        super().__init__()
        if spec.kind != "l1":
            raise ActionMapError(f"an L1RegressionHead needs an l1 spec, got {spec.kind!r}")
        self.spec = spec
        self._add_inputs()
        self.model = _MLPResNet(spec)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Normalized actions `[..., T, D]` for features `[..., T, H]` or `[..., H]`."""
        return self.model(self._inputs(features))

    def loss(self, out: torch.Tensor, actions: torch.Tensor) -> LossTerms:
        """Mean absolute error against the normalized robot-unit actions `[..., T, D]`."""
        target = torch.from_numpy(self.spec.normalize(_numpy(actions))).to(out.device, out.dtype)
        l1 = (out - target).abs().mean()
        zero = l1.new_zeros(())
        return LossTerms(l1, zero, zero, zero)

    def decode(self, out: torch.Tensor, decoder: str | None = None) -> np.ndarray:
        """Actions `[..., T, D]` in robot units (the gripper thresholded); no decoder applies."""
        return self.spec.decode_regression(_numpy(out))

    @torch.no_grad()
    def predict(self, features: torch.Tensor, decoder: str | None = None) -> np.ndarray:
        """Forward pass and decoding: actions `[..., T, D]` in robot units."""
        return self.decode(self(features))


def head_for(spec: HeadSpec) -> _Head:
    """A freshly initialized module for `spec` (heatmap or L1)."""
    return ActionMapHead(spec) if spec.kind == "heatmap" else L1RegressionHead(spec)


def soft_cross_entropy(logits: torch.Tensor, factors, shape) -> torch.Tensor:
    """`logsumexp(z) - sum_b q(b) z(b)` per row of `logits` `[R, bins]`, for the separable
    target `q = fx (x) fy (x) fz` given by its factors `[R, nx]`, `[R, ny]`, `[R, nz]`."""
    fx, fy, fz = factors
    z = logits.reshape(-1, *shape)
    qz = torch.einsum("rijk,rk->rij", z, fz)
    qz = torch.einsum("rij,rj->ri", qz, fy)
    qz = torch.einsum("ri,ri->r", qz, fx)
    return torch.logsumexp(logits, dim=-1) - qz


def heatmap_loss(spec: HeadSpec, out: HeadOutput, actions: torch.Tensor) -> LossTerms:
    """Soft CE per heatmap branch + gripper BCE (or 2-bin CE), each a mean over chunk slots."""
    dim = spec.dim
    if tuple(actions.shape[:-1]) != tuple(out.trans.shape[:-1]) or actions.shape[-1] != dim:
        raise ActionMapError(
            f"actions: shape {tuple(actions.shape)} must be {tuple(out.trans.shape[:-1]) + (dim,)}"
        )
    targets = spec.targets(_numpy(actions).reshape(-1, dim))
    dev, dt = out.trans.device, out.trans.dtype

    def factors(fs):
        return [torch.from_numpy(f).to(dev, dt) for f in fs]

    rows = out.trans.reshape(-1, spec.trans_bins)
    trans = soft_cross_entropy(rows, factors(targets["trans"]), spec.trans_grid.shape).mean()
    zero = trans.new_zeros(())
    rot = zero
    if out.rot is not None:
        r = out.rot.reshape(-1, spec.rot_bins)
        rot = soft_cross_entropy(r, factors(targets["rot"]), spec.rot_grid.shape).mean()
    grip = zero
    if out.grip is not None:
        label = torch.from_numpy(targets["grip"]).to(dev)
        g = out.grip.reshape(-1, spec.grip_bins)
        if spec.grip_bins == 1:
            grip = F.binary_cross_entropy_with_logits(g[:, 0], label.to(g.dtype))
        else:
            grip = F.cross_entropy(g, label.long())
    return LossTerms(trans + rot + grip, trans, rot, grip)


def decode(logits: torch.Tensor, grid, decoder: str = "topk:10:1.0") -> np.ndarray:
    """The core's decoder on a tensor of logits `[..., bins]`: points `[..., 3]` (normalized)."""
    if logits.dtype == torch.bfloat16:
        import ml_dtypes

        arr = logits.detach().cpu().contiguous().view(torch.int16).numpy().view(ml_dtypes.bfloat16)
        return _native.decode(arr, grid, decoder)
    return _native.decode(logits.detach().cpu().contiguous().numpy(), grid, decoder)


__all__ = [
    "ActionMapHead",
    "HeadOutput",
    "L1RegressionHead",
    "LossTerms",
    "ResidualBlock",
    "SPEC_KEY",
    "decode",
    "head_for",
    "heatmap_loss",
    "soft_cross_entropy",
    "spec_of",
]
