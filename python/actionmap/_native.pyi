"""Type stubs of `actionmap._native`, the Rust core (`actionmap-core`) as an extension module.

Array arguments take numpy arrays of float32, float16 or ml_dtypes.bfloat16 (anything else
numpy.asarray accepts is converted first; C-contiguous float32 is read in place) with any
leading batch shape; results are float32 numpy arrays.
"""

from os import PathLike
from typing import Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
Path = Union[str, PathLike]

ABLATION: list[str]
"""The eleven decoders of the paper's ablation, default (`topk:10:1.0`) first."""
FORMAT_VERSION: int
"""The weights-file format version this build reads and writes."""

class ActionMapError(ValueError):
    """Bad input for a head, decoder or file; the message names what and where."""

class Grid:
    """A 3-D voxel grid: per axis `linspace(lo, hi, n)` centers, flattened row-major."""

    def __init__(self, shape: Sequence[int], lo: float = -1.0, hi: float = 1.0, periodic: bool = False) -> None: ...
    @staticmethod
    def from_axes(axes: Sequence[tuple[float, float, int]], periodic: bool = False) -> "Grid":
        """A grid from three `(lo, hi, n)` axes."""
    @staticmethod
    def padded(shape: Sequence[int], pad: float) -> "Grid":
        """A translation grid over `[-1 - pad, 1 + pad]`."""
    @property
    def shape(self) -> tuple[int, int, int]:
        """Bins per axis."""
    @property
    def bins(self) -> int:
        """Total number of voxels."""
    @property
    def axes(self) -> list[tuple[float, float, int]]:
        """`(lo, hi, n)` of each axis."""
    @property
    def periodic(self) -> bool:
        """Whether the axes wrap around."""
    def axis_centers(self, axis: int) -> F32:
        """The centers of one axis, `[n]`."""
    def centers(self) -> F32:
        """Every bin center, `[bins, 3]` in flat order (the exported `*_centers` buffers)."""
    def nearest(self, point: Sequence[float]) -> int:
        """Flat index of the voxel nearest to `point`."""

class HeadSpec:
    """A head's description: layout, grids, sigmas, pad, q01/q99, gripper map, default decoder,
    chunk length, input mode and layer widths (the weights file's header)."""

    @staticmethod
    def create(
        layout: str,
        q01: Sequence[float],
        q99: Sequence[float],
        chunk: int,
        in_dim: int,
        *,
        kind: str = "heatmap",
        trans_grid: Sequence[int] = (48, 48, 24),
        rot_grid: Sequence[int] = (24, 24, 24),
        sigma: float = 0.1,
        sigma_rot: Optional[float] = None,
        pad: Optional[float] = None,
        rot_periodic: bool = False,
        gripper: tuple[float, float] = (-1.0, 1.0),
        grip_bins: Optional[int] = None,
        decoder: str = "topk:10:1.0",
        per_observation: bool = False,
        hidden: int = 512,
        blocks: int = 2,
        trans_hidden: int = 256,
        rot_hidden: int = 128,
        input_norm: bool = False,
    ) -> "HeadSpec":
        """A spec as `trainer fit` builds one (`pad` defaults to `2 sigma`; `kind` is
        `"heatmap"` or `"l1"`)."""
    @staticmethod
    def example() -> "HeadSpec":
        """The core's small example head."""
    @staticmethod
    def from_json(text: str) -> "HeadSpec":
        """From the JSON form (`trainer export`'s `actionmap_spec` metadata)."""
    def to_json(self) -> str:
        """The JSON form."""
    kind: str
    layout: str
    dim: int
    dims: tuple[tuple[int, int, int], Optional[tuple[int, int, int]], Optional[int]]
    chunk: int
    in_dim: int
    per_observation: bool
    feature_shape: list[int]
    hidden: int
    blocks: int
    trans_hidden: int
    rot_hidden: int
    input_norm: bool
    trans_grid: Grid
    rot_grid: Optional[Grid]
    trans_bins: int
    rot_bins: int
    grip_bins: int
    sigma_trans: float
    sigma_rot: float
    pad: float
    q01: list[float]
    q99: list[float]
    gripper: tuple[float, float]
    decoder: str
    param_count: int
    def tensors(self) -> list[tuple[str, list[int], int]]:
        """`(state_dict name, shape, offset)` of every parameter tensor, payload order."""
    def normalize(self, actions: ArrayLike) -> F32:
        """Robot-unit actions `[..., D]` to normalized units, clamped into the grids."""
    def denormalize(self, actions: ArrayLike) -> F32:
        """Normalized actions `[..., D]` back to robot units."""
    def targets(self, actions: ArrayLike) -> dict:
        """Separable Gaussian targets of actions `[..., D]`: `trans` / `rot` (three 1-D factors
        each, or None) and `grip` (bool labels, or None)."""
    def decode(
        self,
        trans: ArrayLike,
        rot: Optional[ArrayLike] = None,
        grip: Optional[ArrayLike] = None,
        decoder: Optional[str] = None,
    ) -> F32:
        """Logits (`[..., bins]` per branch) to actions `[..., D]` in robot units."""
    def decode_regression(self, outputs: ArrayLike) -> F32:
        """An L1 head's outputs `[..., D]` to robot units."""

class Head:
    """A spec and its parameters; the core's forward pass and decoders."""

    def __init__(self, spec: HeadSpec, params: npt.NDArray[np.float32]) -> None: ...
    @staticmethod
    def load(path: Path) -> "Head":
        """Reads a weights file (checked: magic, version, CRC, shapes)."""
    @staticmethod
    def from_bytes(data: bytes) -> "Head":
        """Parses a weights file's bytes."""
    def save(self, path: Path) -> None:
        """Writes the weights file atomically."""
    def to_bytes(self) -> bytes:
        """The weights file's bytes."""
    spec: HeadSpec
    params_array: F32
    def state_dict(self) -> dict[str, F32]:
        """The parameters under their PyTorch `state_dict` names and shapes."""
    def forward(self, features: ArrayLike) -> tuple[F32, Optional[F32], Optional[F32]]:
        """Heatmap logits `[..., T, bins]` per branch for features `[..., T, H]` or `[..., H]`."""
    def forward_regression(self, features: ArrayLike) -> F32:
        """An L1 head's normalized actions `[..., T, D]`."""
    def predict(self, features: ArrayLike, decoder: Optional[str] = None) -> F32:
        """Actions `[..., T, D]` in robot units."""

class Dataset:
    """A features file opened by the host crate (memory-mapped; presence, dtypes, shapes and
    finiteness checked on open, as `trainer fit` checks them)."""

    def __init__(self, path: Path) -> None: ...
    n: int
    t: int
    h: int
    d: int
    per_slot: bool
    task: list[int]
    episode: list[int]
    metadata: dict[str, str]
    def features(self, rows: Sequence[int]) -> F32:
        """Features of `rows` as float32, `[len(rows), T, H]` or `[len(rows), H]`."""
    def actions(self, rows: Optional[Sequence[int]] = None) -> F32:
        """Action chunks of `rows` (all by default), `[len(rows), T, D]`."""
    def split(self, cfg: "FitConfig") -> tuple[I64, I64]:
        """`trainer fit`'s split under `cfg`: `(train, val)` sample indices (whole episodes held
        out per task)."""
    def build_spec(self, cfg: "FitConfig", train: Sequence[int]) -> HeadSpec:
        """`trainer fit`'s head spec: layout, gripper values, exact q01/q99 over `train`."""
    def init_params(self, cfg: "FitConfig", spec: HeadSpec, train: Sequence[int]) -> F32:
        """`trainer fit`'s initial parameters of `spec` for `cfg`'s seed (`tensors()` order),
        the input standardization from `train`'s features."""
    def validate(self, spec: HeadSpec, params: npt.NDArray[np.float32], rows: Sequence[int],
                 batch: int) -> tuple[float, float]:
        """`trainer fit`'s validation of a head on `rows`: `(mean loss, spatial MAE)`."""
    def write_summary(self, path: Path, train: Sequence[int], val: Sequence[int], steps: int,
                      kept: tuple[int, str], stopping: "Stopping",
                      snapshots: Sequence[tuple[int, Path]]) -> None:
        """Writes `trainer fit --summary`'s JSON for a fit on this file."""

PRESETS: list[tuple[str, str]]
"""`trainer fit --preset`'s presets: `(name, what it sets)`."""

class FitConfig:
    """What `trainer fit` can be told: a preset's configuration with settings over it, named as
    its flags (`steps`, `lr_end`, `trans_grid`, `schedule`, `metric`, `save_at`, `snapshot`,
    ...; None is skipped), checked as `trainer fit` checks it. Every setting reads back as an
    attribute (`cfg.steps`)."""

    def __init__(self, preset: str = "cpu", **settings) -> None: ...
    def as_dict(self) -> dict:
        """Every setting by name."""
    def __getattr__(self, name: str): ...
    def learning_rate(self, step: int) -> float:
        """`trainer fit`'s learning rate at step `step` (0-based)."""
    def kept(self, stopping: "Stopping", done: int) -> tuple[int, str]:
        """The step whose weights a fit of `done` steps keeps, and why."""
    def is_rule_step(self, done: int) -> bool:
        """Whether the validation after `done` steps is one the budget rule reads."""
    def validates_after(self, done: int) -> bool:
        """Whether a fit validates after `done` steps (the rule's steps and the last)."""
    def trains(self, stopping: "Stopping", step: int) -> bool:
        """Whether a fit trains step `step` (0-based): until the rule fires, then only as far
        as the last `save_at` snapshot."""
    def kept_params(self, stopping: "Stopping", last: F32) -> F32:
        """The weights a fit keeps: the rule's best under `patience` > 0, else `last`."""

class Sampler:
    """`trainer fit`'s batch order: seeded epochs over the training samples."""

    def __init__(self, train: npt.NDArray[np.int64], seed: int) -> None: ...
    def next(self, batch: int) -> I64:
        """The next `batch` samples."""
    def state(self) -> dict:
        """`order`, `cursor`, `rng`: everything to resume the same stream."""
    @staticmethod
    def from_state(order: npt.NDArray[np.int64], cursor: int, rng: int) -> "Sampler": ...
    def draws_from(self, train: npt.NDArray[np.int64]) -> bool:
        """Whether its epochs are over exactly the training samples `train`."""
    def __len__(self) -> int: ...

class Stopping:
    """`trainer fit`'s budget rule: observes validations, says improved / wait / stop, keeps
    the best weights."""

    def __init__(self) -> None: ...
    def observe(self, cfg: FitConfig, step: int, loss: float, mae: float,
                params: Optional[npt.NDArray[np.float32]] = None) -> str:
        """`"improved"`, `"wait"` or `"stop"` under `cfg`'s metric and patience."""
    history: list[dict]
    best: Optional[int]
    best_validation: Optional[dict]
    best_params: Optional[F32]
    stopped: bool
    since_best: int
    def state(self) -> dict:
        """`history`, `best`, `best_params`, `stopped`: everything a checkpoint needs."""
    @staticmethod
    def from_state(history: Sequence[tuple[int, float, float]], best: Optional[int],
                   best_params: Optional[npt.NDArray[np.float32]], stopped: bool) -> "Stopping": ...

def snapshot_path(head: Path, step: int) -> str:
    """`--save-at`'s weights path after `step` steps of the fit whose output is `head`."""

def decode(logits: ArrayLike, grid: Grid, decoder: str = "topk:10:1.0") -> F32:
    """Heatmap logits `[..., bins]` to points `[..., 3]` in normalized units."""

def confidence(logits: ArrayLike, grid: Grid, decoder: str = "topk:10:1.0") -> tuple[F32, F32]:
    """`(peak_mass, entropy)`, each `[...]`, of logits `[..., bins]`."""

def parse_decoder(spec: str) -> str:
    """The canonical text form of a decoder spec; raises ActionMapError on a bad one."""

def blob(grid: Grid, points: ArrayLike, sigma: float) -> list[F32]:
    """The Gaussian target's three 1-D factors for points `[..., 3]`."""

def soft_cross_entropy(logits: ArrayLike, grid: Grid, points: ArrayLike, sigma: float) -> F32:
    """The core's soft cross-entropy of logits `[..., bins]` against the targets of points."""

def quantiles(values: ArrayLike) -> tuple[list[float], list[float]]:
    """Exact per-column q01 / q99 of `[N, D]` values."""
