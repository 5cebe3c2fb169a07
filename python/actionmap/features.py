"""The features file `trainer fit` reads (README, "The features file"): writing it in chunks and
reading it back in batches.

| tensor | shape | dtype |
|---|---|---|
| `features` | `[N, T, H]` (per chunk slot) or `[N, H]` (per observation) | f32, bf16, f16 |
| `actions` | `[N, T, D]`, robot units | f32 |
| `task`, `episode` (optional) | `[N]` | i64 |
| `index` (optional) | `[N]` frame index (LeRobot's global `index`), for joining | i64 |

`FeaturesWriter` streams rows to one spill file per tensor and assembles the safetensors file at
`close`, so a dataset larger than RAM is written with memory for one chunk; the output appears
atomically (temporary file, fsync, rename) and an error leaves any existing file untouched.
`FeaturesFile` reads it through the host crate's `Dataset`, the trainer's own reader.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import ml_dtypes
import numpy as np

from . import _native
from ._native import ActionMapError

_FEATURE_DTYPES = {
    "f32": (np.dtype(np.float32), "F32"),
    "bf16": (np.dtype(ml_dtypes.bfloat16), "BF16"),
    "f16": (np.dtype(np.float16), "F16"),
}
_FIXED = {  # name -> (numpy dtype, safetensors dtype)
    "actions": (np.dtype(np.float32), "F32"),
    "task": (np.dtype(np.int64), "I64"),
    "episode": (np.dtype(np.int64), "I64"),
    "index": (np.dtype(np.int64), "I64"),
}
_COPY_BLOCK = 16 << 20


def _to_numpy(x) -> np.ndarray:
    """A numpy array of `x` (a torch tensor goes through the CPU; bfloat16 stays bfloat16)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu()
        if str(x.dtype) == "torch.bfloat16":
            import torch

            return x.contiguous().view(torch.int16).numpy().view(ml_dtypes.bfloat16)
        return x.numpy()
    return np.asarray(x)


def _first_bad(a: np.ndarray) -> tuple[int, ...] | None:
    bad = ~np.isfinite(a.astype(np.float32, copy=False))
    if not bad.any():
        return None
    return tuple(int(i) for i in np.argwhere(bad)[0])


class FeaturesWriter:
    """Appends rows of `features`, `actions` and optional `task` / `episode` / `index` and writes
    the features file at `close` (or at the end of a `with` block).

    `dtype` is the stored features type: `"f32"`, `"bf16"` or `"f16"`. `layout` (e.g.
    `"xyz rpy g"`) and `gripper` (`(open, close)`) go to the metadata `trainer fit` reads.
    `actions` may be left out for an intermediate file of features and `index` only (see
    `actionmap.lerobot.join`).
    """

    def __init__(self, path, dtype: str = "f32", layout: str | None = None, gripper=None,
                 metadata: dict | None = None):
        if dtype not in _FEATURE_DTYPES:
            raise ActionMapError(f"features dtype {dtype!r}: expected one of f32, bf16, f16")
        self.path = Path(path)
        self.dtype = dtype
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        if layout is not None:
            self.metadata["layout"] = str(layout)
        if gripper is not None:
            self.metadata["gripper_open"], self.metadata["gripper_close"] = map(repr, map(float, gripper))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._dir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._files: dict[str, object] = {}
        self._shapes: dict[str, tuple[int, ...]] = {}
        self.rows = 0
        self._closed = False

    def __enter__(self) -> "FeaturesWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _put(self, name: str, a: np.ndarray, dtype: np.dtype) -> None:
        tail = tuple(a.shape[1:])
        if name in self._shapes and self._shapes[name] != tail:
            raise ActionMapError(
                f"{self.path}: `{name}` rows have shape {tail}, earlier rows {self._shapes[name]}"
            )
        self._shapes[name] = tail
        f = self._files.get(name)
        if f is None:
            f = self._files[name] = open(self._dir / name, "wb")
        f.write(np.ascontiguousarray(a.astype(dtype, copy=False)).tobytes())

    def append(self, features, actions=None, task=None, episode=None, index=None) -> None:
        """Appends `B` rows: `features` `[B, T, H]` or `[B, H]`, `actions` `[B, T, D]`, and
        `[B]` integer `task` / `episode` / `index`. Every call must give the same tensors."""
        if self._closed:
            raise ActionMapError(f"{self.path}: writer already closed")
        given = {"features": features, "actions": actions, "task": task, "episode": episode,
                 "index": index}
        arrays = {k: _to_numpy(v) for k, v in given.items() if v is not None}
        names = set(arrays)
        if self.rows and names != set(self._shapes):
            raise ActionMapError(
                f"{self.path}: append gave {sorted(names)}, earlier appends {sorted(self._shapes)}"
            )
        f = arrays["features"]
        if f.ndim not in (2, 3):
            raise ActionMapError(f"{self.path}: `features` shape {f.shape} must be [B, T, H] or [B, H]")
        b = f.shape[0]
        for name, a in arrays.items():
            if a.ndim == 0 or a.shape[0] != b:
                raise ActionMapError(
                    f"{self.path}: `{name}` shape {a.shape} must have B = {b} rows like `features`"
                )
        for name in ("features", "actions"):
            if name in arrays:
                bad = _first_bad(arrays[name])
                if bad is not None:
                    at = (bad[0] + self.rows,) + bad[1:]
                    raise ActionMapError(f"{self.path}: `{name}` has a non-finite value at index {list(at)}")
        if "actions" in arrays:
            a = arrays["actions"]
            if a.ndim != 3 or (f.ndim == 3 and a.shape[1] != f.shape[1]):
                raise ActionMapError(
                    f"{self.path}: `actions` shape {a.shape} must be [B, T, D] with the features' T"
                )
        for name in ("task", "episode", "index"):
            if name in arrays:
                a = arrays[name]
                if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
                    raise ActionMapError(f"{self.path}: `{name}` must be [B] integers, got {a.dtype} {a.shape}")
        self._put("features", f, _FEATURE_DTYPES[self.dtype][0])
        for name, a in arrays.items():
            if name != "features":
                self._put(name, a, _FIXED[name][0])
        self.rows += b

    def abort(self) -> None:
        """Drops everything appended; the output path is left as it was."""
        for f in self._files.values():
            f.close()
        shutil.rmtree(self._dir, ignore_errors=True)
        self._closed = True

    def close(self) -> Path:
        """Writes the file (atomically) and returns its path."""
        if self._closed:
            return self.path
        try:
            if self.rows == 0:
                raise ActionMapError(f"{self.path}: no rows appended")
            for f in self._files.values():
                f.close()
            header, offset, order = {}, 0, []
            for name, tail in self._shapes.items():
                st = _FEATURE_DTYPES[self.dtype][1] if name == "features" else _FIXED[name][1]
                size = os.path.getsize(self._dir / name)
                header[name] = {"dtype": st, "shape": [self.rows, *tail],
                                "data_offsets": [offset, offset + size]}
                offset += size
                order.append(name)
            if self.metadata:
                header["__metadata__"] = self.metadata
            text = json.dumps(header, separators=(",", ":")).encode()
            text += b" " * (-len(text) % 8)
            tmp = self._dir / "out"
            with open(tmp, "wb") as out:
                out.write(len(text).to_bytes(8, "little"))
                out.write(text)
                for name in order:
                    with open(self._dir / name, "rb") as src:
                        shutil.copyfileobj(src, out, _COPY_BLOCK)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, self.path)
        finally:
            self.abort()
        return self.path


class FeaturesFile:
    """A features file for training in batches: opened by the host crate (`_native.Dataset`,
    memory-mapped, every tensor checked on open exactly as `trainer fit` checks it), rows handed
    out as float32 torch tensors. `native` is that `Dataset` (the trainer's split, head spec,
    validation and summary for this file)."""

    def __init__(self, path):
        self.path = Path(path)
        self.native = _native.Dataset(self.path)
        self.n, self.t, self.h, self.d = self.native.n, self.native.t, self.native.h, self.native.d
        self.per_slot = self.native.per_slot
        self.task = np.asarray(self.native.task, np.int64)
        self.episode = np.asarray(self.native.episode, np.int64)
        self.metadata = self.native.metadata

    def features(self, rows):
        """Features of `rows`, `[len(rows), T, H]` or `[len(rows), H]`, a float32 torch tensor."""
        import torch

        return torch.from_numpy(self.native.features([int(i) for i in rows]))

    def actions(self, rows=None):
        """Actions `[len(rows), T, D]` (all rows by default), a float32 torch tensor."""
        import torch

        return torch.from_numpy(self.native.actions(None if rows is None else [int(i) for i in rows]))
