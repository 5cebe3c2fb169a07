"""`python -m actionmap.torch.train` under `torchrun --nproc-per-node 2` (gloo, CPU): the ranks
agree, the result loads in the core and decodes like `trainer predict`, and a resumed run
reproduces an uninterrupted one."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

import actionmap

from conftest import write_features

TORCHRUN = Path(sys.executable).parent / "torchrun"
FLAGS = ["--batch", "8", "--hidden", "16", "--blocks", "1", "--trans-hidden", "8", "--trans-grid",
         "6x6x4", "--lr", "3e-3", "--threads", "1", "--eval-every", "2", "--quiet"]


@pytest.fixture(scope="module")
def features(tmp_path_factory):
    """A reaching task: the next actions are a fixed function of per-slot features."""
    rng = np.random.default_rng(0)
    n, t, h = 48, 2, 10
    x = rng.standard_normal((n, t, h)).astype(np.float32)
    w = rng.standard_normal((h, 4)).astype(np.float32) / np.sqrt(h)
    a = np.tanh(x @ w).astype(np.float32)
    a[..., 3] = np.where(a[..., 3] > 0, 1.0, -1.0)
    episode = np.repeat(np.arange(12), 4)
    path = tmp_path_factory.mktemp("ddp") / "f.safetensors"
    return write_features(path, x, a, layout="xyz g", task=episode % 2, episode=episode)


def torchrun(*args, nproc=2):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [str(TORCHRUN), "--standalone", f"--nproc-per-node={nproc}", "-m", "actionmap.torch.train",
           *map(str, args)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


def test_two_ranks_train_one_head_the_core_loads(features, tmp_path, trainer):
    head = tmp_path / "head.amap"
    torchrun(features, "-o", head, "--steps", "6", "--checkpoint-every", "3", "--rank-params",
             tmp_path / "ranks", *FLAGS)
    r0, r1 = (np.load(tmp_path / "ranks" / f"rank{r}.npy") for r in (0, 1))
    assert np.array_equal(r0, r1)
    loaded = actionmap.load(head)
    assert np.array_equal(loaded.params_array, r0)
    trainer("inspect", head)
    # Decodes like `trainer predict`: the same decoder on trainer's own logits gives its actions
    # exactly, and the core's forward pass gives them to float rounding.
    trainer("predict", head, features, "-o", tmp_path / "pred.safetensors", "--logits")
    pred = load_file(str(tmp_path / "pred.safetensors"))
    spec = loaded.spec
    assert np.array_equal(spec.decode(pred["translation"], None, pred["gripper"]).reshape(pred["actions"].shape),
                          pred["actions"])
    x = load_file(str(features))["features"]
    assert np.allclose(loaded.predict(x), pred["actions"], atol=1e-4)


def test_resume_reproduces_the_uninterrupted_run(features, tmp_path):
    straight, resumed = tmp_path / "a.amap", tmp_path / "b.amap"
    torchrun(features, "-o", straight, "--steps", "6", "--checkpoint-every", "0", *FLAGS)
    torchrun(features, "-o", resumed, "--steps", "3", "--checkpoint-every", "3", *FLAGS)
    assert (tmp_path / "b.amap.ckpt.pt").exists()
    torchrun(features, "-o", resumed, "--steps", "6", "--checkpoint-every", "3", "--resume", *FLAGS)
    assert np.array_equal(actionmap.load(straight).params_array, actionmap.load(resumed).params_array)


def test_bad_flags_are_clear_errors(features, tmp_path):
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(features), "-o",
                        str(tmp_path / "x.amap"), "--trans-grid", "6x6"], capture_output=True, text=True)
    assert r.returncode == 2 and "expected three positive sizes" in r.stderr
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(tmp_path / "missing.safetensors")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "missing.safetensors: No such file or directory" in r.stderr
