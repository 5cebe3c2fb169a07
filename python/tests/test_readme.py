"""The README's "From Python" snippets run as written, in order, in one namespace (the LeRobot
one on a tiny dataset made with LeRobot's API under the name the snippet uses)."""

import os
import re

import numpy as np
import pytest

import actionmap

from conftest import ROOT


def snippets() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## From Python\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def make_lerobot_dataset(root):
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    lrd = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    features = {"action": {"dtype": "float32", "shape": (7,), "names": None}}
    ds = lrd.LeRobotDataset.create("local/readme", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for n in (12, 9, 15):
        for _ in range(n):
            ds.add_frame({"action": rng.uniform(-1, 1, 7).astype(np.float32), "task": "reach"})
        ds.save_episode()
    ds.finalize()


def test_from_python_snippets_run(tmp_path, monkeypatch, trainer):
    code = snippets()
    assert len(code) == 4, "the section's python snippets changed: update this test"
    monkeypatch.chdir(tmp_path)
    make_lerobot_dataset(tmp_path / "tiny-lerobot")
    namespace: dict = {}
    for block in code:
        exec(compile(block, "README.md", "exec"), namespace)
    assert actionmap.load("tuned.amap").spec == actionmap.load("head.amap").spec
    for f in ("features.safetensors", "joined.safetensors"):
        trainer("fit", f, "-o", f"{f}.amap", "--steps", "2", "--batch", "4", "--hidden", "16",
                "--trans-hidden", "8", "--rot-hidden", "8", "--trans-grid", "6x6x4",
                "--rot-grid", "4x4x4", "--quiet", "--checkpoint-every", "0")
    trainer("inspect", "head.amap")
