"""ActionMap's voxel heatmap action head from Python.

The native module is the Rust core (`actionmap-core`) itself: weights files, the head's forward
pass, every decoder by its text form, confidences, normalization with the stored q01/q99 and
the separable Gaussian target, over numpy arrays of any leading batch shape (float32, float16,
or ml_dtypes' bfloat16; C-contiguous float32 is read in place). Errors are `ActionMapError`
(a `ValueError`) with the core's message.

`actionmap.torch` holds the PyTorch module of the head and the DDP trainer, `actionmap.record`
the backbone feature recorder, `actionmap.lerobot` the LeRobot v3 dataset reader and
`actionmap.features` the features file the trainer reads.
"""

import ml_dtypes as _ml_dtypes  # registers numpy's bfloat16 dtype

from ._native import (
    ABLATION,
    FORMAT_VERSION,
    ActionMapError,
    Grid,
    Head,
    HeadSpec,
    blob,
    confidence,
    decode,
    parse_decoder,
    quantiles,
    soft_cross_entropy,
)

bfloat16 = _ml_dtypes.bfloat16


def load(path) -> Head:
    """Reads a weights file (`.amap`) written by `trainer fit`, `Head.save` or the DDP trainer."""
    return Head.load(path)


__all__ = [
    "ABLATION",
    "FORMAT_VERSION",
    "ActionMapError",
    "Grid",
    "Head",
    "HeadSpec",
    "bfloat16",
    "blob",
    "confidence",
    "decode",
    "load",
    "parse_decoder",
    "quantiles",
    "soft_cross_entropy",
]
