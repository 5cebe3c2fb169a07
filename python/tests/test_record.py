"""`actionmap.record`: hooks on a tiny randomly initialised transformers decoder (the stand-in
backbone: no weights are downloadable here) stream features the trainer accepts."""

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file
from transformers import LlamaConfig, LlamaForCausalLM

import actionmap
from actionmap import ActionMapError
from actionmap.features import FeaturesFile, FeaturesWriter
from actionmap.record import Recorder

T, HIDDEN = 4, 32


@pytest.fixture(scope="module")
def backbone():
    torch.manual_seed(0)
    cfg = LlamaConfig(vocab_size=64, hidden_size=HIDDEN, intermediate_size=64, num_hidden_layers=2,
                      num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=64)
    return LlamaForCausalLM(cfg).eval()


def prompts(rng, b):
    """Prompt tokens followed by T action-token placeholders (as OpenVLA-OFT appends them)."""
    return torch.cat([torch.from_numpy(rng.integers(3, 64, (b, 6))), torch.full((b, T), 2)], dim=1)


@pytest.mark.parametrize("dtype", ["f32", "bf16"])
def test_recorded_features_are_the_layers_action_token_states(backbone, tmp_path, trainer, dtype):
    rng = np.random.default_rng(0)
    path = tmp_path / "f.safetensors"
    expected, all_actions = [], []
    with Recorder(backbone, path, layer="model.layers.0", pick=lambda h: h[:, -T:], dtype=dtype,
                  layout="xyz g", gripper=(-1, 1)) as rec:
        for step in range(5):  # several writes: the file is assembled from chunks
            ids = prompts(rng, 3)
            with torch.no_grad():
                out = backbone(ids, output_hidden_states=True)
            expected.append(out.hidden_states[1][:, -T:].numpy())
            actions = rng.uniform(-1, 1, (3, T, 4)).astype(np.float32)
            all_actions.append(actions)
            rec.write(actions=actions, task=np.full(3, step % 2), episode=np.full(3, step))
    assert rec.rows == 15
    f = load_file(str(path)) if dtype == "f32" else None
    data = FeaturesFile(path)
    assert (data.n, data.t, data.h, data.d, data.per_slot) == (15, T, HIDDEN, 4, True)
    got = data.features(np.arange(15)).numpy()
    want = np.concatenate(expected)
    if dtype == "f32":
        assert np.array_equal(f["features"], want)
    else:
        assert np.array_equal(got, want.astype(actionmap.bfloat16).astype(np.float32))
    assert np.array_equal(data.actions().numpy(), np.concatenate(all_actions))
    assert data.episode.tolist() == [s for s in range(5) for _ in range(3)]
    # trainer fit accepts the file.
    trainer("fit", path, "-o", tmp_path / "h.amap", "--steps", "3", "--batch", "4", "--hidden", "16",
            "--trans-hidden", "8", "--trans-grid", "6x6x4", "--quiet", "--checkpoint-every", "0")
    assert actionmap.load(tmp_path / "h.amap").spec.in_dim == HIDDEN


def test_input_capture_and_per_observation(backbone, tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "obs.safetensors"
    with Recorder(backbone, path, layer="lm_head", capture="input", pick=lambda h: h[:, -1]) as rec:
        ids = prompts(rng, 2)
        with torch.no_grad():
            out = backbone(ids, output_hidden_states=True)
        rec.write(actions=np.zeros((2, T, 7), np.float32))
    data = FeaturesFile(path)
    assert not data.per_slot and data.h == HIDDEN
    # lm_head reads the final norm's output, the last of hidden_states.
    assert np.allclose(data.features([0, 1]).numpy(), out.hidden_states[-1][:, -1].numpy())


def test_misuse_is_a_clear_error_and_leaves_no_file(backbone, tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "bad.safetensors"
    with pytest.raises(ActionMapError, match="no such submodule"):
        Recorder(backbone, path, layer="model.nope")
    with pytest.raises(ActionMapError, match="2 passes were recorded"):
        with Recorder(backbone, path, layer="model.layers.1", pick=lambda h: h[:, -T:]) as rec:
            backbone(prompts(rng, 1))
            backbone(prompts(rng, 1))
            rec.write(actions=np.zeros((1, T, 4), np.float32))
    assert not path.exists() and not list(tmp_path.iterdir())
    with pytest.raises(ActionMapError, match=r"`actions` has a non-finite value at index \[3, 1, 2\]"):
        with FeaturesWriter(path) as w:
            w.append(features=np.zeros((3, T, 5), np.float32), actions=np.zeros((3, T, 4), np.float32))
            bad = np.zeros((2, T, 4), np.float32)
            bad[0, 1, 2] = np.nan
            w.append(features=np.zeros((2, T, 5), np.float32), actions=bad)
    assert not path.exists()
