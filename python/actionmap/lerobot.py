"""LeRobot v3 datasets: per-frame action chunks the way `delta_timestamps` build them, joined with
recorded features into the features file `trainer fit` reads.

A v3 dataset is `meta/info.json` (fps, features), `meta/episodes/*/*.parquet` (each episode's
`dataset_from_index` / `dataset_to_index`), `meta/tasks.parquet` and `data/*/*.parquet` (one row
per frame: `action`, `index`, `episode_index`, `frame_index`, `task_index`, ...). For
`delta_timestamps = [k / fps for k in range(T)]` LeRobot returns, for frame `i` of an episode
`[from, to)`, the actions at `clamp(i + k, from, to - 1)` and `action_is_pad = i + k >= to`;
`chunks` does the same for every frame at once. Only pyarrow is needed (not LeRobot itself).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._native import ActionMapError
from .features import FeaturesWriter


@dataclass
class Frames:
    """Every frame of a dataset, ordered by its global `index`."""

    index: np.ndarray  # [N] int64
    episode: np.ndarray  # [N] int64
    task: np.ndarray  # [N] int64
    action: np.ndarray  # [N, D] float32
    fps: float
    episode_bounds: dict  # episode -> (from, to) global indices
    tasks: list  # task_index -> task string


@dataclass
class Chunks:
    """Action chunks per frame: `actions[i]` is frame `index[i]`'s chunk `[T, D]`."""

    index: np.ndarray  # [N]
    actions: np.ndarray  # [N, T, D] float32
    is_pad: np.ndarray  # [N, T] bool
    episode: np.ndarray  # [N]
    task: np.ndarray  # [N]

    def rows(self, index) -> np.ndarray:
        """Positions of the frames with global indices `index` (an error names a missing one)."""
        index = np.asarray(index, np.int64)
        pos = np.searchsorted(self.index, index)
        ok = (pos < len(self.index)) & (self.index[np.minimum(pos, len(self.index) - 1)] == index)
        if not ok.all():
            raise ActionMapError(f"frame index {int(index[~ok][0])} is not in the dataset")
        return pos


def _parquet_files(root: Path, sub: str) -> list[Path]:
    files = sorted((root / sub).glob("*/*.parquet"))
    if not files:
        raise ActionMapError(f"{root}: no parquet files under {sub}/ (not a LeRobot v3 dataset?)")
    return files


def read_frames(root, key: str = "action") -> Frames:
    """Reads the actions, episode and task indices of the LeRobot v3 dataset at `root`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (OSError, ValueError) as e:
        raise ActionMapError(f"{root}: cannot read meta/info.json: {e}") from e
    version = info.get("codebase_version", "")
    if not str(version).startswith("v3"):
        raise ActionMapError(f"{root}: codebase_version {version!r}, this reader knows v3.x")
    if key not in info.get("features", {}):
        raise ActionMapError(f"{root}: no feature {key!r} (features: {sorted(info.get('features', {}))})")
    cols = [key, "index", "episode_index", "task_index"]
    tables = []
    for f in _parquet_files(root, "data"):
        t = pq.read_table(f)
        missing = [c for c in cols if c not in t.column_names]
        if missing:
            raise ActionMapError(f"{f}: missing columns {missing}")
        tables.append(t.select(cols))
    table = pa.concat_tables(tables)
    index = table["index"].to_numpy().astype(np.int64)
    order = np.argsort(index, kind="stable")
    action = np.asarray(table[key].combine_chunks().flatten().to_numpy(zero_copy_only=False),
                        dtype=np.float32)
    d = action.size // max(len(index), 1)
    action = action.reshape(len(index), d)[order]
    frames = Frames(
        index=index[order],
        episode=table["episode_index"].to_numpy().astype(np.int64)[order],
        task=table["task_index"].to_numpy().astype(np.int64)[order],
        action=action,
        fps=float(info["fps"]),
        episode_bounds={},
        tasks=[],
    )
    if len(np.unique(frames.index)) != len(frames.index):
        raise ActionMapError(f"{root}: duplicate frame indices in data/")
    bad = ~np.isfinite(frames.action)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ActionMapError(f"{root}: `{key}` of frame {int(frames.index[i])} is non-finite at [{j}]")
    for f in _parquet_files(root, "meta/episodes"):
        t = pq.read_table(f, columns=["episode_index", "dataset_from_index", "dataset_to_index"])
        for e, a, b in zip(*(t[c].to_pylist() for c in t.column_names)):
            frames.episode_bounds[int(e)] = (int(a), int(b))
    for e in np.unique(frames.episode):
        if int(e) not in frames.episode_bounds:
            raise ActionMapError(f"{root}: episode {int(e)} is not in meta/episodes")
        a, b = frames.episode_bounds[int(e)]
        got = frames.index[frames.episode == e]
        if got.min() != a or got.max() != b - 1 or len(got) != b - a:
            raise ActionMapError(
                f"{root}: episode {int(e)} has frames {int(got.min())}..{int(got.max())} ({len(got)}), "
                f"meta/episodes says [{a}, {b})"
            )
    tasks_file = root / "meta" / "tasks.parquet"
    if tasks_file.exists():
        t = pq.read_table(tasks_file).to_pandas()
        frames.tasks = [name for name, _ in sorted(zip(t.index, t["task_index"]), key=lambda p: p[1])]
    return frames


def delta_indices(delta_timestamps, fps: float, tolerance_s: float = 1e-4) -> np.ndarray:
    """Frame offsets of `delta_timestamps` (seconds) at `fps`, checked as LeRobot checks them:
    every timestamp within `tolerance_s` of a frame."""
    d = np.asarray(delta_timestamps, np.float64) * fps
    k = np.round(d)
    if np.any(np.abs(d - k) > tolerance_s * fps):
        raise ActionMapError(f"delta_timestamps {list(delta_timestamps)} are not multiples of 1/{fps} s")
    return k.astype(np.int64)


def chunks(source, horizon: int | None = None, delta_timestamps=None, key: str = "action") -> Chunks:
    """Action chunks for every frame of a dataset (a root path or its `Frames`): the actions at
    offsets `0..horizon-1` (or `delta_timestamps`), clamped to the episode, as LeRobot does."""
    frames = source if isinstance(source, Frames) else read_frames(source, key)
    if (horizon is None) == (delta_timestamps is None):
        raise ActionMapError("give exactly one of horizon and delta_timestamps")
    offsets = (np.arange(horizon, dtype=np.int64) if horizon is not None
               else delta_indices(delta_timestamps, frames.fps))
    if len(offsets) == 0:
        raise ActionMapError("a chunk needs at least one action")
    lo = np.array([frames.episode_bounds[int(e)][0] for e in frames.episode])
    hi = np.array([frames.episode_bounds[int(e)][1] for e in frames.episode])
    want = frames.index[:, None] + offsets[None, :]
    is_pad = (want < lo[:, None]) | (want >= hi[:, None])
    taken = np.clip(want, lo[:, None], hi[:, None] - 1)
    # frames.index is sorted and dense within each episode, so a global index is found by search.
    pos = np.searchsorted(frames.index, taken)
    return Chunks(frames.index, frames.action[pos], is_pad, frames.episode, frames.task)


def join(recorded, root, out, horizon: int | None = None, delta_timestamps=None,
         key: str = "action", layout: str | None = None, gripper=None, block: int = 4096) -> Path:
    """Joins a recorded features file (`features` and the frames' `index`, from
    `actionmap.record.Recorder(...).write(index=...)`) with the dataset's action chunks into a
    features file with `actions`, `task` and `episode`; streams `block` rows at a time."""
    from safetensors import safe_open

    c = chunks(root, horizon, delta_timestamps, key)
    with safe_open(str(recorded), framework="pt") as f:
        names = set(f.keys())
        for need in ("features", "index"):
            if need not in names:
                raise ActionMapError(f"{recorded}: missing tensor `{need}` (record with index=)")
        feats = f.get_slice("features")
        dtype = {"F32": "f32", "BF16": "bf16", "F16": "f16"}.get(feats.get_dtype())
        if dtype is None:
            raise ActionMapError(f"{recorded}: `features` dtype {feats.get_dtype()} is not f32/bf16/f16")
        index = f.get_tensor("index").numpy().astype(np.int64)
        pos = c.rows(index)
        n = feats.get_shape()[0]
        if n != len(index):
            raise ActionMapError(f"{recorded}: {n} feature rows but {len(index)} indices")
        if len(feats.get_shape()) == 3 and feats.get_shape()[1] != c.actions.shape[1]:
            raise ActionMapError(
                f"{recorded}: features have T = {feats.get_shape()[1]} slots, chunks have {c.actions.shape[1]}"
            )
        with FeaturesWriter(out, dtype=dtype, layout=layout, gripper=gripper) as w:
            for start in range(0, n, block):
                p = pos[start:start + block]
                w.append(features=feats[start:start + block], actions=c.actions[p],
                         task=c.task[p], episode=c.episode[p], index=index[start:start + block])
    return Path(out)
