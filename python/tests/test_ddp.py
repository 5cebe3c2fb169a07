"""`python -m actionmap.torch.train` under `torchrun --nproc-per-node 2` (gloo, CPU): the ranks
agree, the result loads in the core and decodes like `trainer predict`, a resumed run reproduces
an uninterrupted one (budget rule included), the rule stops and keeps what `trainer fit`'s does,
the split is `trainer fit`'s, and every flag of `trainer fit` is accepted."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

import actionmap
from actionmap._native import FitConfig
from actionmap.features import FeaturesFile
from actionmap.torch import train

from conftest import ROOT, write_features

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


def summary_of(path):
    return json.loads(Path(path).read_text())


@pytest.mark.parametrize("head,extra", [("heatmap", []), ("l1", []), ("heatmap", ["--standardize"])])
def test_two_ranks_train_the_weights_trainer_fit_trains(features, tmp_path, trainer, head, extra):
    """The same flags give `trainer fit`'s run: its initial weights, split, spec, batches,
    schedule (cosine after a warm-up), AdamW with weight decay and loss, so the two ranks end
    on its weights and validations up to float summation order. A recipe piece that differed
    (a batch drawn otherwise, another learning rate, torch's own initialization) moves the
    weights by about the learning rate per step, orders of magnitude past the tolerance."""
    flags = ["--head", head, "--steps", "8", "--schedule", "cosine", "--warmup", "2", "--lr-end",
             "1e-3", "--weight-decay", "0.01", *extra, *FLAGS]  # FLAGS: --eval-every 2
    torchrun(features, "-o", tmp_path / "ddp.amap", "--summary", tmp_path / "ddp.json", *flags)
    trainer("fit", features, "-o", tmp_path / "fit.amap", "--summary", tmp_path / "fit.json", *flags)
    ddp, fit = actionmap.load(tmp_path / "ddp.amap"), actionmap.load(tmp_path / "fit.amap")
    assert ddp.spec == fit.spec and ddp.spec.input_norm == bool(extra)
    ds, cfg = FeaturesFile(features).native, FitConfig(head=head)
    init = ds.init_params(cfg, fit.spec, ds.split(cfg)[0].tolist())
    moved = np.abs(fit.params_array - init).max()
    gap = np.abs(ddp.params_array - fit.params_array).max()
    print(f"{head}: largest gap {gap:.3g}, largest move {moved:.3g}")
    assert moved > 1e-2 and gap < 1e-3 * moved, (gap, moved)
    a, b = summary_of(tmp_path / "ddp.json"), summary_of(tmp_path / "fit.json")
    assert [v["step"] for v in a["validations"]] == [v["step"] for v in b["validations"]] == [2, 4, 6, 8]
    for va, vb in zip(a["validations"], b["validations"]):
        assert va["loss"] == pytest.approx(vb["loss"], rel=1e-4)
        assert va["mae"] == pytest.approx(vb["mae"], rel=1e-3)


def test_resume_reproduces_the_uninterrupted_run_with_the_budget_rule(features, tmp_path):
    # The rule validates every 2 steps; the checkpoint after step 4 carries its state (two
    # validations, the best weights), so the resumed run keeps and reports what the straight one does.
    rule = ["--patience", "3", "--metric", "loss", "--save-at", "4,8"]
    straight, resumed = tmp_path / "a.amap", tmp_path / "b.amap"
    torchrun(features, "-o", straight, "--steps", "8", "--checkpoint-every", "0", "--summary",
             tmp_path / "a.json", *rule, *FLAGS)
    torchrun(features, "-o", resumed, "--steps", "4", "--checkpoint-every", "4", *rule, *FLAGS)
    st = torch.load(tmp_path / "b.amap.ckpt.pt", weights_only=False)
    assert [v[0] for v in st["stopping"]["history"]] == [2, 4]
    assert st["stopping"]["best_params"] is not None
    torchrun(features, "-o", resumed, "--steps", "8", "--checkpoint-every", "4", "--resume",
             "--summary", tmp_path / "b.json", *rule, *FLAGS)
    assert np.array_equal(actionmap.load(straight).params_array, actionmap.load(resumed).params_array)
    a, b = summary_of(tmp_path / "a.json"), summary_of(tmp_path / "b.json")
    # Snapshots are listed by the run that wrote them (as `trainer fit --resume` lists them).
    assert [s["step"] for s in a.pop("snapshots")] == [4, 8] and [s["step"] for s in b.pop("snapshots")] == [8]
    assert a == b and [v["step"] for v in a["validations"]] == [2, 4, 6, 8]
    for step in (4, 8):
        assert np.array_equal(actionmap.load(tmp_path / f"a.step{step}.amap").params_array,
                              actionmap.load(tmp_path / f"b.step{step}.amap").params_array)


def test_the_budget_rule_stops_and_keeps_what_trainer_fit_does(features, tmp_path, trainer):
    # At --lr 0 the weights never change, so the validation metric never improves on its first
    # value: the rule must stop after --patience validations and keep the first validated weights.
    flags = ["--steps", "20", "--lr", "0", "--patience", "2", "--save-at", "8"]  # FLAGS: --eval-every 2
    tiny = [f for f in FLAGS if f not in ("--lr", "3e-3")]
    torchrun(features, "-o", tmp_path / "ddp.amap", "--summary", tmp_path / "ddp.json", *flags, *tiny)
    trainer("fit", features, "-o", tmp_path / "fit.amap", "--summary", tmp_path / "fit.json",
            *flags, *tiny)
    ddp, fit = summary_of(tmp_path / "ddp.json"), summary_of(tmp_path / "fit.json")
    assert (ddp["steps"], ddp["kept_step"], ddp["stopped_early"]) == (8, 2, True)
    for key in ("steps", "kept_step", "stopped_early", "train_episodes", "val_episodes"):
        assert ddp[key] == fit[key], key
    assert [v["step"] for v in ddp["validations"]] == [v["step"] for v in fit["validations"]] == [2, 4, 6]
    number = re.compile(r"\d+\.\d+")
    assert number.sub("X", ddp["reason"]) == number.sub("X", fit["reason"])
    assert "went on to step 8 for the --save-at snapshots only" in ddp["reason"]
    assert [s["step"] for s in ddp["snapshots"]] == [8]
    # The kept weights are the step-2 ones, which at --lr 0 are the initial and the last ones too.
    assert np.array_equal(actionmap.load(tmp_path / "ddp.amap").params_array,
                          actionmap.load(tmp_path / "ddp.step8.amap").params_array)


def test_the_split_is_trainer_fits(tmp_path, trainer):
    """Same file, seed and fractions: the same held-out episodes and training samples as
    `trainer fit --summary`, in sample indices."""
    data = ROOT / "data" / "metaworld-mt10.safetensors"
    recipe = ["--fraction", "0.5", "--val-fraction", "0.25", "--seed", "3"]
    tiny = ["--steps", "1", "--batch", "8", "--hidden", "16", "--blocks", "1", "--trans-hidden", "8",
            "--trans-grid", "6x6x4", "--eval-every", "0", "--checkpoint-every", "0", "--quiet"]
    fit = trainer("fit", data, "-o", tmp_path / "fit.amap", "--summary", tmp_path / "fit.json",
                  *recipe, *tiny)
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(data), "-o",
                        str(tmp_path / "ddp.amap"), "--summary", str(tmp_path / "ddp.json"),
                        "--threads", "1", *recipe, *tiny], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fit_json, ddp_json = summary_of(tmp_path / "fit.json"), summary_of(tmp_path / "ddp.json")
    native = actionmap._native.Dataset(data)
    episode = np.asarray(native.episode)
    train, val = native.split(FitConfig("cpu", fraction=0.5, val_fraction=0.25, seed=3))
    assert np.array_equal(np.flatnonzero(np.isin(episode, fit_json["train_episodes"])), train)
    assert np.array_equal(np.flatnonzero(np.isin(episode, fit_json["val_episodes"])), val)
    assert ddp_json["train_episodes"] == fit_json["train_episodes"]
    assert ddp_json["val_episodes"] == fit_json["val_episodes"]
    counts = re.compile(r"(\d+) train / (\d+) val samples")
    assert counts.search(r.stderr).groups() == counts.search(fit.stderr).groups() == (str(len(train)), str(len(val)))
    # The same head spec: layout, gripper values and q01/q99 of the same training samples.
    assert actionmap.load(tmp_path / "ddp.amap").spec == actionmap.load(tmp_path / "fit.amap").spec


def test_it_takes_every_flag_of_trainer_fit(trainer):
    help_text = trainer("fit", "-h").stdout
    fit_flags = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", help_text)) - {"--help"}
    ddp_flags = {o for a in train.parser()._actions for o in a.option_strings}
    assert fit_flags and fit_flags <= ddp_flags, sorted(fit_flags - ddp_flags)
    presets = set(re.search(r"--preset <PRESET>.*?\[possible values: ([^\]]*)\]", help_text, re.S)
                  .group(1).replace(" ", "").split(","))
    assert presets == {name for name, _ in actionmap._native.PRESETS}


def test_bad_flags_are_clear_errors(features, tmp_path):
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(features), "-o",
                        str(tmp_path / "x.amap"), "--trans-grid", "6x6"], capture_output=True, text=True)
    assert r.returncode == 2 and "expected three positive sizes" in r.stderr
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(tmp_path / "missing.safetensors")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "missing.safetensors: No such file or directory" in r.stderr
    r = subprocess.run([sys.executable, "-m", "actionmap.torch.train", str(features), "-o",
                        str(tmp_path / "x.amap"), "--eval-every", "5", "--save-at", "7"],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "--save-at step 7 is not a positive multiple of --eval-every 5" in r.stderr


def test_bf16_precision_trains_under_autocast(features, tmp_path):
    """`--precision bf16` (trainer fit's flag) runs the forward pass and loss under
    torch.autocast(bfloat16): the ranks stay equal, the head loads, and the weights are not
    f32's (autocast engaged) yet close to them (same recipe, rounded products)."""
    runs = {}
    for precision in ("f32", "bf16"):
        out = tmp_path / precision
        torchrun(features, "-o", out / "head.amap", "--steps", "6", "--precision", precision,
                 "--rank-params", out / "ranks", *FLAGS)
        r0, r1 = (np.load(out / "ranks" / f"rank{r}.npy") for r in (0, 1))
        assert np.array_equal(r0, r1)
        runs[precision] = actionmap.load(out / "head.amap").params_array
    gap = np.abs(runs["bf16"] - runs["f32"]).max()
    assert 0 < gap < 0.05, gap
