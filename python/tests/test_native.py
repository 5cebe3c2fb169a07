"""The native module: the core's decoders, heads, targets and weights files from numpy."""

import ml_dtypes
import numpy as np
import pytest
from safetensors.numpy import save_file

import actionmap
from actionmap import ActionMapError, Grid, Head, HeadSpec

from conftest import random_params, small_spec


def peaked(grid, points, rng, noise=0.05, width=0.15):
    """Log-Gaussian logits `[..., bins]` around each point, plus noise."""
    c = grid.centers()
    pts = np.asarray(points, np.float32)
    d2 = ((c[None] - pts.reshape(-1, 1, 3)) ** 2).sum(-1)
    z = -d2 / (2 * width**2) + noise * rng.standard_normal(d2.shape)
    return z.astype(np.float32).reshape(*pts.shape[:-1], grid.bins)


def test_decode_any_leading_shape_and_dtype():
    rng = np.random.default_rng(0)
    grid = Grid([16, 12, 8], -1.2, 1.2)
    pts = rng.uniform(-0.9, 0.9, size=(2, 3, 3)).astype(np.float32)
    z = peaked(grid, pts, rng)
    u = actionmap.decode(z, grid)
    assert u.shape == (2, 3, 3) and u.dtype == np.float32
    assert np.abs(u - pts).max() < 0.1
    # One row at a time gives the same numbers (the batch is only a loop).
    assert np.array_equal(actionmap.decode(z[1, 2], grid), u[1, 2])
    # float16 / bfloat16 decode the float32 rounding of the same logits.
    for dt in (np.float16, ml_dtypes.bfloat16):
        zl = z.astype(dt)
        assert np.array_equal(actionmap.decode(zl, grid), actionmap.decode(zl.astype(np.float32), grid))
    # Strided input is converted, not misread.
    zt = np.ascontiguousarray(np.swapaxes(z, 0, 1))
    assert np.array_equal(actionmap.decode(np.swapaxes(zt, 0, 1), grid), u)
    # Every decoder of the ablation parses and decodes close to the peak on sharp heatmaps.
    sharp = peaked(grid, pts, rng, noise=0.0, width=0.05)
    for d in actionmap.ABLATION:
        assert actionmap.parse_decoder(d) == d
        if d.startswith("mean:1000") or d.startswith("softargmax:1.0"):
            continue  # these average far beyond the peak by design
        assert np.abs(actionmap.decode(sharp, grid, d) - pts).max() < 0.15, d


def test_decode_matches_trainer_decode(tmp_path, trainer):
    spec = small_spec()
    head = Head(spec, random_params(spec))
    head.save(tmp_path / "h.amap")
    rng = np.random.default_rng(1)
    n = 7
    logits = {
        "translation": rng.standard_normal((n, spec.trans_bins)).astype(np.float32) * 3,
        "rotation": rng.standard_normal((n, spec.rot_bins)).astype(np.float32) * 3,
        "gripper": rng.standard_normal((n, 1)).astype(np.float32),
    }
    save_file(logits, str(tmp_path / "logits.safetensors"))
    for d in ("topk:10:1.0", "softargmax:0.3", "mean:100", "argmax", "topk:100:1.0:fast"):
        trainer("decode", tmp_path / "h.amap", tmp_path / "logits.safetensors", "-o",
                tmp_path / "out.safetensors", "--decoder", d)
        from safetensors.numpy import load_file

        want = load_file(str(tmp_path / "out.safetensors"))["actions"]
        got = spec.decode(logits["translation"], logits["rotation"], logits["gripper"], d)
        assert np.array_equal(got, want), d


def test_errors_name_what_and_where():
    grid = Grid([4, 4, 4])
    z = np.zeros((2, 3, 64), np.float32)
    z[1, 2, 17] = np.nan
    with pytest.raises(ActionMapError, match=r"logits\[1, 2\]: logits: non-finite value at index 17"):
        actionmap.decode(z, grid)
    with pytest.raises(ActionMapError, match=r"shape \[2, 3, 63\] must end in 64"):
        actionmap.decode(z[..., :63], grid)
    with pytest.raises(TypeError, match="dtype float64 is not supported"):
        actionmap.decode(np.zeros(64), grid)
    with pytest.raises(ActionMapError, match='decoder "topk:0:1": invalid parameter k = 0'):
        actionmap.decode(np.zeros(64, np.float32), grid, "topk:0:1")
    with pytest.raises(ActionMapError, match='decoder "top:3": decoder spec must be'):
        actionmap.decode(np.zeros(64, np.float32), grid, "top:3")
    with pytest.raises(ActionMapError, match="invalid grid axis"):
        Grid([0, 4, 4])
    assert issubclass(ActionMapError, ValueError)


def test_confidence_of_peaked_and_flat():
    grid = Grid([8, 8, 8])
    z = np.zeros((2, 512), np.float32)
    z[0, 100] = 30.0
    peak, ent = actionmap.confidence(z, grid)
    assert peak.shape == ent.shape == (2,)
    assert peak[0] > 0.99 and ent[0] < 0.01
    assert abs(peak[1] - 10 / 512) < 1e-6 and abs(ent[1] - 1.0) < 1e-5


def test_targets_are_the_separable_blob():
    spec = small_spec()
    rng = np.random.default_rng(2)
    actions = rng.uniform(-0.6, 0.9, size=(4, spec.dim)).astype(np.float32)
    actions[:, 6] = [-1, 1, 0.5, -0.2]
    t = spec.targets(actions)
    fx, fy, fz = t["trans"]
    assert fx.shape == (4, 6) and fy.shape == (4, 5) and fz.shape == (4, 4)
    for f in (*t["trans"], *t["rot"]):
        assert np.allclose(f.sum(-1), 1.0, atol=1e-6)
    assert t["grip"].tolist() == [False, True, True, False]
    # The factors are those of the blob at the normalized (clamped) translation.
    u = spec.normalize(actions)
    b = actionmap.blob(spec.trans_grid, u[:, :3], spec.sigma_trans)
    for a, c in zip(b, t["trans"]):
        assert np.array_equal(a, c)
    # The core's soft CE equals logsumexp(z) - <q, z> with the dense product of the factors.
    z = rng.standard_normal((4, spec.trans_bins)).astype(np.float32)
    dense = np.einsum("ni,nj,nk->nijk", fx, fy, fz).reshape(4, -1)
    m = z.max(-1, keepdims=True)
    ref = (np.log(np.exp(z - m).sum(-1)) + m[:, 0]) - (dense * z).sum(-1)
    ce = actionmap.soft_cross_entropy(z, spec.trans_grid, u[:, :3], spec.sigma_trans)
    assert np.allclose(ce, ref, rtol=1e-5, atol=1e-5)


def test_normalize_round_trip_and_quantiles():
    spec = small_spec()
    a = np.array([[0.1, -0.2, 0.3, 0.0, 0.1, 0.2, 1.0]], np.float32)
    u = spec.normalize(a)
    assert np.allclose(spec.denormalize(u), a, atol=1e-6)
    assert u[0, 6] == 1.0  # the gripper is not normalized
    v = np.random.default_rng(3).standard_normal((1000, 3)).astype(np.float32)
    q01, q99 = actionmap.quantiles(v)
    assert np.allclose(q01, np.quantile(v, 0.01, axis=0), atol=1e-6)
    assert np.allclose(q99, np.quantile(v, 0.99, axis=0), atol=1e-6)


def test_weights_file_round_trip_and_corruption(tmp_path):
    spec = small_spec(per_observation=True)
    params = random_params(spec)
    h = Head(spec, params)
    path = tmp_path / "h.amap"
    h.save(path)
    back = actionmap.load(path)
    assert back.spec == spec
    assert np.array_equal(back.params_array, params)
    assert HeadSpec.from_json(spec.to_json()) == spec
    sd = back.state_dict()
    assert list(sd)[:4] == ["slot_embed.weight", "trunk.0.weight", "trunk.0.bias", "trunk.1.weight"]
    assert sd["trunk.1.weight"].shape == (spec.hidden, spec.in_dim)
    data = bytearray(path.read_bytes())
    data[100] ^= 1
    with pytest.raises(ActionMapError, match="checksum mismatch"):
        Head.from_bytes(bytes(data))
    with pytest.raises(ActionMapError, match="truncated"):
        Head.from_bytes(bytes(data[:-3]))
    with pytest.raises(ActionMapError, match=r"weights payload: expected \d+ elements"):
        Head(spec, params[:-1])


def test_head_forward_and_predict_shapes():
    spec = small_spec()
    h = Head(spec, random_params(spec))
    x = np.random.default_rng(4).standard_normal((2, 5, spec.chunk, spec.in_dim)).astype(np.float32)
    t, r, g = h.forward(x)
    assert t.shape == (2, 5, spec.chunk, spec.trans_bins)
    assert r.shape == (2, 5, spec.chunk, spec.rot_bins) and g.shape == (2, 5, spec.chunk, 1)
    a = h.predict(x)
    assert a.shape == (2, 5, spec.chunk, spec.dim)
    assert np.array_equal(a, spec.decode(t, r, g))
    assert np.array_equal(h.predict(x.astype(ml_dtypes.bfloat16)),
                          h.predict(x.astype(ml_dtypes.bfloat16).astype(np.float32)))
    x[1, 3, 2, 5] = np.inf
    with pytest.raises(ActionMapError, match=r"features\[1, 3\]: features: non-finite value at index 29"):
        h.forward(x)
    with pytest.raises(ActionMapError, match="must end in"):
        h.forward(x[..., :-1])


def test_stubs_and_docstrings_cover_the_native_module():
    import ast
    from pathlib import Path

    from actionmap import _native

    tree = ast.parse((Path(actionmap.__file__).parent / "_native.pyi").read_text())

    def names(body):
        out = {n.name for n in body if isinstance(n, (ast.ClassDef, ast.FunctionDef))}
        return out | {n.target.id for n in body if isinstance(n, ast.AnnAssign)}

    assert {n for n in dir(_native) if not n.startswith("_")} == names(tree.body)
    # Dunder methods (`__init__`, `__len__`, `__getattr__`) are in the stubs for the type checker
    # only: the check covers the public members and their docstrings.
    classes = {c.name: {n for n in names(c.body) if not n.startswith("_")}
               for c in tree.body if isinstance(c, ast.ClassDef)}
    for name in names(tree.body) - {"ABLATION", "FORMAT_VERSION"}:
        obj = getattr(_native, name)
        assert obj.__doc__, name
        if name in classes and obj is not ActionMapError:
            members = {a: m for a, m in vars(obj).items() if not a.startswith("_")}
            assert set(members) == classes[name], name
            for attr, member in members.items():
                assert member.__doc__, f"{name}.{attr}"


def test_features_file_is_checked_by_the_trainers_reader(tmp_path):
    from actionmap.features import FeaturesFile

    x = np.zeros((4, 2, 5), np.float32)
    x[2, 1, 3] = np.nan
    save_file({"features": x, "actions": np.zeros((4, 2, 3), np.float32)}, str(tmp_path / "f.safetensors"))
    with pytest.raises(ActionMapError, match=r"tensor `features` has a non-finite value NaN at index \[2, 1, 3\]"):
        FeaturesFile(tmp_path / "f.safetensors")
    x[2, 1, 3] = 1.5
    save_file({"features": x, "actions": np.zeros((4, 2, 3), np.float32)}, str(tmp_path / "f.safetensors"))
    f = FeaturesFile(tmp_path / "f.safetensors")
    assert (f.n, f.t, f.h, f.d, f.per_slot) == (4, 2, 5, 3, True)
    assert float(f.features([2])[0, 1, 3]) == 1.5 and f.episode.tolist() == [0, 1, 2, 3]
    with pytest.raises(ActionMapError, match=r"row 4 out of range 0..4"):
        f.features([4])
