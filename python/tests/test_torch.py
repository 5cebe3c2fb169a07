"""`actionmap.torch`: the module against the core's forward pass, `trainer fit`'s loss and
gradients, and the `trainer export` / `import` round trip."""

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file
from safetensors.torch import save_file

from actionmap import ActionMapError, Head
from actionmap.torch import ActionMapHead, L1RegressionHead, head_for, spec_of

from conftest import random_params, small_spec, write_features

SPECS = {
    "xyz rpy g, per slot": dict(layout="xyz rpy g"),
    "xyz g, per observation": dict(layout="xyz g", per_observation=True),
    "xyz rpy g, two gripper bins": dict(layout="xyz rpy g", grip_bins=2),
}


def module_for(spec, seed=0):
    """The module loaded from a weights file with deterministic random parameters."""
    m = head_for(spec)
    native = Head(spec, random_params(spec, seed))
    state = {k: torch.from_numpy(v) for k, v in native.state_dict().items()}
    state.update({k: v for k, v in m.state_dict().items() if k.endswith("_centers")})
    m.load_state_dict(state, strict=True)
    return m, native


def batch(spec, n=5, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, *spec.feature_shape)).astype(np.float32)
    q01, q99 = np.array(spec.q01), np.array(spec.q99)
    a = rng.uniform(q01 - 0.3, q99 + 0.3, size=(n, spec.chunk, spec.dim)).astype(np.float32)
    if spec.dims[2] is not None:
        a[..., spec.dims[2]] = rng.choice([-1.0, 1.0], size=(n, spec.chunk))
    return x, a


def test_state_dict_names_are_the_published_ones():
    m = ActionMapHead(small_spec())
    names = list(m.state_dict())
    assert [n for n in names if not n.endswith("_centers")][:6] == ["trunk.0.weight", "trunk.0.bias", "trunk.1.weight", "trunk.1.bias",
                         "trunk.3.ffn.0.weight", "trunk.3.ffn.0.bias"]
    assert {"trunk.4.ffn.1.weight", "trans_head.0.weight", "trans_head.2.bias", "rot_head.2.weight",
            "grip_head.weight", "trans_centers", "rot_centers"} <= set(names)
    params = {n for n, _ in m.named_parameters()}
    assert params == {name for name, _, _ in m.spec.tensors()}
    l1 = L1RegressionHead(small_spec(kind="l1"))
    assert {n for n, _ in l1.named_parameters()} == {name for name, _, _ in l1.spec.tensors()}


@pytest.mark.parametrize("case", SPECS)
def test_forward_logits_match_the_core(case):
    spec = small_spec(**SPECS[case])
    m, native = module_for(spec)
    x, _ = batch(spec)
    with torch.no_grad():
        out = m(torch.from_numpy(x))
    t, r, g = native.forward(x)
    for got, want in ((out.trans, t), (out.rot, r), (out.grip, g)):
        assert (got is None) == (want is None)
        if want is not None:
            assert np.allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)
    rot = None if out.rot is None else out.rot.numpy()
    assert np.array_equal(m.decode(out), spec.decode(out.trans.numpy(), rot, out.grip.numpy()))


def test_l1_forward_matches_the_core():
    spec = small_spec(kind="l1")
    m, native = module_for(spec)
    x, _ = batch(spec)
    with torch.no_grad():
        out = m(torch.from_numpy(x)).numpy()
    assert np.allclose(out, native.forward_regression(x), rtol=1e-5, atol=1e-5)
    assert np.allclose(m.predict(torch.from_numpy(x)), native.predict(x), atol=1e-5)


@pytest.mark.parametrize("case", [*SPECS, "l1"])
def test_loss_and_gradients_match_trainer_fit(case, tmp_path, loss_grad):
    spec = small_spec(kind="l1") if case == "l1" else small_spec(**SPECS[case])
    m, native = module_for(spec, seed=3)
    x, a = batch(spec, n=6, seed=4)
    native.save(tmp_path / "h.amap")
    write_features(tmp_path / "f.safetensors", x, a, layout=spec.layout)
    ref = load_file(str(loss_grad(tmp_path / "h.amap", tmp_path / "f.safetensors", tmp_path / "g.safetensors")))
    terms = m.loss(m(torch.from_numpy(x)), torch.from_numpy(a))
    terms.total.backward()
    # The trainer's terms: translation, rotation, gripper, L1 (the L1 head's total).
    l1 = terms.total if case == "l1" else terms.total * 0
    for got, want in zip([terms.trans, terms.rot, terms.grip, l1], ref["loss"]):
        got = float(got.detach())
        assert abs(got - want) <= 1e-4 * max(abs(want), 1e-3), (got, want)
    for name, p in m.named_parameters():
        g, w = p.grad.numpy(), ref[name]
        scale = np.abs(w).max()
        assert np.abs(g - w).max() <= 1e-4 * scale + 1e-7, (name, np.abs(g - w).max(), scale)


def test_export_load_state_dict_import_is_lossless(tmp_path, trainer):
    spec = small_spec()
    _, native = module_for(spec, seed=5)
    native.save(tmp_path / "h.amap")
    trainer("export", tmp_path / "h.amap", "--format", "torch", "-o", tmp_path / "sd.safetensors")
    m = ActionMapHead.from_state_dict(tmp_path / "sd.safetensors")
    assert m.spec == spec and spec_of(tmp_path / "sd.safetensors") == spec
    # Fine-tuning would happen here; the state_dict goes back as PyTorch saves it.
    state = {k: v.contiguous() for k, v in m.state_dict().items()}
    save_file(state, str(tmp_path / "tuned.safetensors"))
    trainer("import", tmp_path / "tuned.safetensors", "--spec-from", tmp_path / "h.amap", "-o",
            tmp_path / "back.amap")
    assert (tmp_path / "back.amap").read_bytes() == (tmp_path / "h.amap").read_bytes()
    # The module's own weights file is the same bytes too.
    m.save_weights(tmp_path / "own.amap")
    assert (tmp_path / "own.amap").read_bytes() == (tmp_path / "h.amap").read_bytes()
    assert np.array_equal(ActionMapHead.from_weights(tmp_path / "own.amap").flat_params(), m.flat_params())


def test_fine_tuning_moves_the_loss_and_comes_back_unchanged(tmp_path, trainer):
    spec = small_spec(layout="xyz g")
    m, _ = module_for(spec, seed=6)
    x, a = batch(spec, n=16, seed=7)
    xt, at = torch.from_numpy(x), torch.from_numpy(a)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2, weight_decay=0.0)
    first = None
    for _ in range(30):
        opt.zero_grad()
        loss = m.loss(m(xt), at).total
        first = first if first is not None else float(loss.detach())
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.7 * first
    m.save_weights(tmp_path / "tuned.amap")
    trainer("inspect", tmp_path / "tuned.amap")
    back = Head.load(tmp_path / "tuned.amap")
    assert np.allclose(back.predict(x), m.predict(xt), atol=1e-5)


def test_bad_input_is_a_clear_error():
    spec = small_spec()
    m = ActionMapHead(spec)
    with pytest.raises(ActionMapError, match=r"features: shape \(2, 3, 11\) must end in \(3, 12\)"):
        m(torch.zeros(2, 3, 11))
    out = m(torch.zeros(2, 3, 12))
    with pytest.raises(ActionMapError, match="actions: shape"):
        m.loss(out, torch.zeros(2, 3, 6))
    bad = torch.zeros(2, 3, 7)
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ActionMapError, match=r"actions\[5\]: action: non-finite value at index 0"):
        m.loss(out, bad)
    with pytest.raises(ActionMapError, match="needs a heatmap spec"):
        ActionMapHead(small_spec(kind="l1"))
