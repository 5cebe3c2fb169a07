"""The trainer's recipe through the native module: presets and settings (`FitConfig`), the
initial weights, the learning-rate schedule, the loop's rules, the batch order (`Sampler`) and
the budget rule (`Stopping`)."""

import numpy as np
import pytest

import actionmap
from actionmap._native import PRESETS, ActionMapError, FitConfig, Sampler, Stopping

from actionmap.features import FeaturesFile
from conftest import write_features


def test_presets_are_the_trainers():
    assert [name for name, _ in PRESETS] == ["cpu", "oft", "pi05", "metaworld"]
    mw = FitConfig("metaworld")
    assert (mw.hidden, mw.trans_hidden, list(mw.trans_grid)) == (256, 128, [24, 24, 12])
    assert (mw.steps, mw.patience, mw.eval_every) == (12000, 6, 500)
    pi = FitConfig("pi05", steps=30000)
    assert (pi.schedule, pi.warmup, pi.steps) == ("cosine", 1000, 30000)
    assert FitConfig("oft").batch == 64 and FitConfig().hidden == 512
    with pytest.raises(ActionMapError, match="preset \"gpu\""):
        FitConfig("gpu")


def test_settings_override_the_preset_as_trainer_fit_flags_do():
    c = FitConfig("metaworld", patience=0, lr=1e-3, trans_grid=[8, 8, 4], metric="loss",
                  layout="xyz g", gripper=(-1, 0.6), steps=None)
    assert (c.patience, c.metric, c.layout, c.gripper) == (0, "loss", "xyz g", (-1.0, pytest.approx(0.6)))
    assert c.steps == 12000, "None leaves the preset's value"
    assert c.lr_end == c.lr, "--lr alone under the constant schedule sets both"
    with pytest.raises(ActionMapError, match="batch must be at least 1"):
        FitConfig(batch=0)
    with pytest.raises(ActionMapError, match="--save-at step 150 is not a positive multiple of --eval-every 100"):
        FitConfig(save_at=[150], snapshot="head.amap")
    with pytest.raises(ActionMapError, match="stpes: no such setting"):
        FitConfig(stpes=3)
    with pytest.raises(ActionMapError, match="metric \"mse\""):
        FitConfig(metric="mse")


def test_the_learning_rate_is_trainer_fits_schedule():
    pi = FitConfig("pi05", steps=30000)
    assert pi.learning_rate(0) == pytest.approx(5e-8, rel=1e-5)
    assert pi.learning_rate(1000) == pytest.approx(5e-5, rel=1e-5)
    assert pi.learning_rate(30000) == pytest.approx(3e-5, rel=1e-5)
    assert FitConfig(lr=1e-3).learning_rate(7) == pytest.approx(1e-3)


def test_the_sampler_draws_epochs_and_resumes_from_its_state():
    s = Sampler(np.arange(10, 17), seed=3)
    assert sorted(np.concatenate([s.next(4), s.next(3)])) == list(range(10, 17))
    copy = Sampler.from_state(**s.state())
    for _ in range(5):
        assert np.array_equal(s.next(3), copy.next(3))
    assert len(Sampler(np.array([1, 2]), 0).next(5)) == 2
    with pytest.raises(ActionMapError, match="negative sample index -1"):
        Sampler(np.array([-1]), 0)


def test_the_budget_rule_says_improved_wait_stop_and_keeps_the_best():
    cfg = FitConfig(patience=3)
    rule = Stopping()
    seq = [(1, 0.5), (2, 0.4), (3, 0.45), (4, 0.41), (5, 0.4)]
    verdicts = [rule.observe(cfg, step, 10 - mae, mae, np.full(2, step, np.float32)) for step, mae in seq]
    assert verdicts == ["improved", "improved", "wait", "wait", "stop"]
    assert rule.stopped and rule.best == 1 and rule.best_validation["step"] == 2
    assert np.array_equal(rule.best_params, [2, 2])
    assert cfg.kept(rule, 5)[0] == 2 and "the rule stopped at step 5" in cfg.kept(rule, 5)[1]
    back = Stopping.from_state(**rule.state())
    assert back.history == rule.history and np.array_equal(back.best_params, rule.best_params)
    # The metric decides: under `loss` (10 - mae here) the worst MAE is the best loss.
    by_loss = Stopping()
    for step, mae in seq:
        by_loss.observe(FitConfig(metric="loss"), step, 10 - mae, mae)
    assert by_loss.best_validation["step"] == 1 and by_loss.best_params is None
    with pytest.raises(ActionMapError, match="best validation"):
        Stopping.from_state([], 0, None, False)


def test_init_params_are_trainer_fits_initial_weights(tmp_path, trainer):
    # At --lr 0 AdamW moves nothing: the weights one step of `trainer fit` writes are its
    # initial ones, which the DDP trainer starts from.
    rng = np.random.default_rng(1)
    x = rng.standard_normal((16, 2, 6)).astype(np.float32)
    a = np.tanh(rng.standard_normal((16, 2, 4))).astype(np.float32)
    episode = np.repeat(np.arange(8), 2)
    data = write_features(tmp_path / "f.safetensors", x, a, layout="xyz g", task=episode % 2,
                          episode=episode)
    for head, seed in [("heatmap", 5), ("l1", 0)]:
        out = tmp_path / f"{head}.amap"
        trainer("fit", data, "-o", out, "--head", head, "--seed", seed, "--steps", "1", "--lr", "0",
                "--hidden", "16", "--blocks", "1", "--trans-hidden", "8", "--trans-grid", "6x6x4",
                "--eval-every", "0", "--checkpoint-every", "0", "--quiet")
        fitted = actionmap.load(out)
        ds, cfg = FeaturesFile(data).native, FitConfig(head=head, seed=seed)
        train = ds.split(cfg)[0].tolist()
        init = ds.init_params(cfg, fitted.spec, train)
        assert np.array_equal(init, fitted.params_array), head
        other = FitConfig(head=head, seed=seed + 1)
        assert not np.array_equal(init, ds.init_params(other, fitted.spec, train))


def test_the_loop_rules_are_trainer_fits():
    c = FitConfig(steps=250, eval_every=100, save_at=[200], snapshot="head.amap", patience=2)
    assert [d for d in range(1, 251) if c.validates_after(d)] == [100, 200, 250]
    assert c.is_rule_step(200) and not c.is_rule_step(250)
    running = Stopping()
    assert c.trains(running, 249) and not c.trains(running, 250)
    best = np.ones(3, np.float32)
    stopped = Stopping.from_state([(100, 1.0, 0.5), (200, 2.0, 0.7)], 0, best, True)
    assert c.trains(stopped, 199) and not c.trains(stopped, 200), "on only for the snapshot"
    last = np.zeros(3, np.float32)
    assert np.array_equal(c.kept_params(stopped, last), best)
    assert np.array_equal(FitConfig().kept_params(stopped, last), last), "no rule: the last weights"
    assert np.array_equal(c.kept_params(Stopping(), last), last), "nothing validated yet"


def test_the_sampler_knows_the_samples_it_draws_from():
    s = Sampler(np.arange(5, 9), seed=0)
    s.next(3)
    back = Sampler.from_state(**s.state())
    assert back.draws_from(np.array([8, 7, 6, 5])) and not back.draws_from(np.arange(5, 8))
