"""`actionmap.lerobot` on a tiny LeRobot v3 dataset made with LeRobot's own dataset API: chunks
equal LeRobot's `delta_timestamps` items, and the joined features train with `trainer fit`."""

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")

import actionmap  # noqa: E402
from actionmap import ActionMapError, lerobot  # noqa: E402
from actionmap.features import FeaturesFile  # noqa: E402
from actionmap.record import Recorder  # noqa: E402

FPS, T = 10, 4
EPISODES = [6, 9, 3, 5]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "tiny"
    features = {
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        "observation.state": {"dtype": "float32", "shape": (5,), "names": None},
    }
    ds = lerobot_dataset.LeRobotDataset.create("local/tiny", fps=FPS, features=features, root=root,
                                               use_videos=False)
    rng = np.random.default_rng(0)
    for ep, n in enumerate(EPISODES):
        for _ in range(n):
            a = rng.uniform(-1, 1, 7).astype(np.float32)
            a[6] = rng.choice([-1.0, 1.0])
            ds.add_frame({"action": a, "observation.state": rng.standard_normal(5).astype(np.float32),
                          "task": f"task {ep % 2}"})
        ds.save_episode()
    ds.finalize()
    return root


def test_chunks_match_lerobots_delta_timestamps(dataset):
    c = lerobot.chunks(dataset, horizon=T)
    assert c.actions.shape == (sum(EPISODES), T, 7)
    ref = lerobot_dataset.LeRobotDataset("local/tiny", root=dataset,
                                         delta_timestamps={"action": [k / FPS for k in range(T)]})
    for i in range(len(ref)):
        item = ref[i]
        p = c.rows([int(item["index"])])[0]
        assert np.array_equal(c.actions[p], item["action"].numpy()), i
        assert np.array_equal(c.is_pad[p], item["action_is_pad"].numpy()), i
        assert c.episode[p] == int(item["episode_index"]) and c.task[p] == int(item["task_index"])
    frames = lerobot.read_frames(dataset)
    assert frames.tasks == ["task 0", "task 1"] and frames.fps == FPS
    # delta_timestamps in seconds give the same chunks; off-grid ones are refused as LeRobot does.
    same = lerobot.chunks(frames, delta_timestamps=[k / FPS for k in range(T)])
    assert np.array_equal(same.actions, c.actions)
    with pytest.raises(ActionMapError, match="not multiples of 1/10"):
        lerobot.chunks(frames, delta_timestamps=[0.0, 0.05])


def test_recorded_features_join_and_train(dataset, tmp_path, trainer):
    # Features "recorded" from a stand-in backbone over the frames' states, with their indices.
    ref = lerobot_dataset.LeRobotDataset("local/tiny", root=dataset)
    torch.manual_seed(0)
    backbone = torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.Tanh(), torch.nn.Linear(16, 16))
    recorded = tmp_path / "recorded.safetensors"
    with Recorder(backbone, recorded, layer="1", dtype="bf16") as rec:
        for start in range(0, len(ref), 8):
            items = [ref[i] for i in range(start, min(start + 8, len(ref)))]
            with torch.no_grad():
                backbone(torch.stack([it["observation.state"] for it in items]))
            rec.write(index=np.array([int(it["index"]) for it in items]))
    out = lerobot.join(recorded, dataset, tmp_path / "joined.safetensors", horizon=T,
                       layout="xyz rpy g", block=5)
    data = FeaturesFile(out)
    assert (data.n, data.t, data.d, data.per_slot) == (sum(EPISODES), T, 7, False)
    c = lerobot.chunks(dataset, horizon=T)
    assert np.array_equal(data.actions().numpy(), c.actions)
    assert data.episode.tolist() == c.episode.tolist()
    trainer("fit", out, "-o", tmp_path / "h.amap", "--steps", "3", "--batch", "4", "--hidden", "16",
            "--trans-hidden", "8", "--rot-hidden", "8", "--trans-grid", "6x6x4", "--rot-grid", "4x4x4",
            "--quiet", "--checkpoint-every", "0")
    head = actionmap.load(tmp_path / "h.amap")
    assert head.spec.per_observation and head.spec.layout == "xyz rpy g"


def test_not_a_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(ActionMapError, match="cannot read meta/info.json"):
        lerobot.read_frames(tmp_path)
