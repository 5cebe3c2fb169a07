"""Shared fixtures: the repository, the `trainer` binary and its `loss_grad` example (built once
per session with cargo unless ACTIONMAP_TRAINER / ACTIONMAP_LOSS_GRAD point at them)."""

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import actionmap

ROOT = Path(__file__).resolve().parents[2]


def _cargo_build() -> Path:
    for args in (["-p", "actionmap-cli", "--bin", "trainer"],
                 ["-p", "actionmap-trainer", "--example", "loss_grad"]):
        subprocess.run(["cargo", "build", "--release", "-q", *args], cwd=ROOT, check=True)
    out = os.environ.get("CARGO_TARGET_DIR", str(ROOT / "target"))
    return Path(out) / "release"


@pytest.fixture(scope="session")
def release_dir() -> Path:
    if "ACTIONMAP_TRAINER" in os.environ:
        return Path(os.environ["ACTIONMAP_TRAINER"]).parent
    return _cargo_build()


@pytest.fixture(scope="session")
def trainer(release_dir):
    """Runs `trainer ARGS...`, raising with its stderr on failure."""
    exe = Path(os.environ.get("ACTIONMAP_TRAINER", release_dir / "trainer"))

    def run(*args, check=True):
        r = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
        if check and r.returncode != 0:
            raise AssertionError(f"trainer {' '.join(map(str, args))} failed:\n{r.stderr}")
        return r

    return run


@pytest.fixture(scope="session")
def loss_grad(release_dir):
    exe = Path(os.environ.get("ACTIONMAP_LOSS_GRAD", release_dir / "examples" / "loss_grad"))

    def run(head, features, out):
        subprocess.run([str(exe), str(head), str(features), str(out)], check=True)
        return out

    return run


def random_params(spec, seed=0, scale=0.3):
    """Deterministic parameters for `spec` (LayerNorm gains near 1)."""
    rng = np.random.default_rng(seed)
    parts = []
    for name, shape, _ in spec.tensors():
        n = int(np.prod(shape))
        if ".ffn.0." in name or name.startswith("trunk.0.") or "layer_norm" in name:
            v = (1.0 if name.endswith("weight") else 0.0) + 0.1 * rng.standard_normal(n)
        else:
            fan_in = shape[1] if len(shape) == 2 else 16
            v = scale * rng.standard_normal(n) / np.sqrt(fan_in) * 3
        parts.append(v.astype(np.float32))
    return np.concatenate(parts)


def small_spec(layout="xyz rpy g", chunk=3, in_dim=12, per_observation=False, kind="heatmap",
               grip_bins=None):
    dim = {"xyz rpy g": 7, "xyz g": 4, "xyz": 3, "xyz rpy": 6}[layout]
    q01 = [-0.5 - 0.1 * i for i in range(dim)]
    q99 = [0.5 + 0.2 * i for i in range(dim)]
    return actionmap.HeadSpec.create(
        layout, q01, q99, chunk, in_dim, kind=kind, trans_grid=[6, 5, 4], rot_grid=[4, 4, 3],
        sigma=0.2, hidden=16, blocks=2, trans_hidden=10, rot_hidden=8,
        per_observation=per_observation, grip_bins=grip_bins,
    )


def write_features(path, features, actions, layout=None, task=None, episode=None):
    from actionmap.features import FeaturesWriter

    with FeaturesWriter(path, layout=layout) as w:
        w.append(features=features, actions=actions, task=task, episode=episode)
    return path
