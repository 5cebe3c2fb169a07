"""Features from a backbone: forward hooks that stream a layer's action-token hidden states into
the features file `trainer fit` (and `python -m actionmap.torch.train`) read.

    with Recorder(model, "features.safetensors", layer="model.layers.11",
                  pick=lambda h: h[:, -8:], dtype="bf16") as rec:
        for batch in loader:
            model(batch["input_ids"])
            rec.write(actions=batch["actions"], task=batch["task"], episode=batch["episode"])

`layer` names any submodule (`model.get_submodule`), or is the module itself; `capture="input"`
takes the layer's input instead of its output (the hidden states an output projection reads).
`pick` maps the captured tensor to the features of each sample, `[B, T, H]` (one vector per
chunk slot) or `[B, H]`. Each `write` pairs the features of exactly one forward pass with its
labels; rows go to disk as they come (see `actionmap.features.FeaturesWriter`).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from ._native import ActionMapError
from .features import FeaturesWriter


def hidden_states(output) -> torch.Tensor:
    """The hidden-state tensor of a layer's output: the tensor itself, the first element of a
    tuple (transformers' decoder layers), or `last_hidden_state` of a model output."""
    if isinstance(output, torch.Tensor):
        return output
    if hasattr(output, "last_hidden_state"):
        return output.last_hidden_state
    if isinstance(output, (tuple, list)) and output and isinstance(output[0], torch.Tensor):
        return output[0]
    raise ActionMapError(
        f"cannot find hidden states in a {type(output).__name__}: pass pick= to select them"
    )


class Recorder:
    """Records `pick(hidden states of layer)` at every forward pass of `model` into `path`."""

    def __init__(self, model: nn.Module, path, layer: str | nn.Module | None = None,
                 pick: Callable[[torch.Tensor], torch.Tensor] | None = None,
                 capture: str = "output", dtype: str = "f32", layout: str | None = None,
                 gripper=None, metadata: dict | None = None):
        if capture not in ("output", "input"):
            raise ActionMapError(f"capture {capture!r}: expected \"output\" or \"input\"")
        if layer is None:
            target = model
        elif isinstance(layer, str):
            try:
                target = model.get_submodule(layer)
            except AttributeError as e:
                raise ActionMapError(f"layer {layer!r}: no such submodule ({e})") from e
        else:
            target = layer
        self.pick = pick or (lambda h: h)
        self.writer = FeaturesWriter(path, dtype=dtype, layout=layout, gripper=gripper,
                                     metadata=metadata)
        self._captured: list[torch.Tensor] = []
        if capture == "output":
            self._handle = target.register_forward_hook(
                lambda _m, _inputs, output: self._keep(hidden_states(output)))
        else:
            self._handle = target.register_forward_pre_hook(
                lambda _m, inputs: self._keep(hidden_states(inputs)))

    def _keep(self, h: torch.Tensor) -> None:
        f = self.pick(h.detach())
        if f.dim() not in (2, 3):
            raise ActionMapError(
                f"recorded features have shape {tuple(f.shape)}: pick must give [B, T, H] or [B, H]"
            )
        self._captured.append(f.to("cpu"))

    def write(self, actions=None, task=None, episode=None, index=None) -> None:
        """Writes the last forward pass's features with their labels: `actions` `[B, T, D]`
        (robot units), `task` / `episode` / `index` `[B]` integers."""
        if len(self._captured) != 1:
            raise ActionMapError(
                f"write() pairs one forward pass with its labels, but {len(self._captured)} "
                "passes were recorded since the last write"
            )
        self.writer.append(features=self._captured.pop(), actions=actions, task=task,
                           episode=episode, index=index)

    @property
    def rows(self) -> int:
        """Rows written so far."""
        return self.writer.rows

    def close(self):
        """Removes the hook and writes the file; returns its path."""
        self._handle.remove()
        return self.writer.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._handle.remove()
            self.writer.abort()
