//! `FitConfig`: what `trainer fit` can be told, from the trainer's own presets and checks; the
//! learning-rate schedule and the kept-step rule read from it.

use std::path::PathBuf;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, GripperMap};
use actionmap_trainer::optim::{learning_rate, Schedule};
use actionmap_trainer::stopping::Metric;
use actionmap_trainer::{FitConfig as Config, Preset};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error;
use crate::stopping::Stopping;

/// A training configuration: a preset's (`trainer fit --preset`) with explicit settings over it.
#[pyclass(frozen, module = "actionmap._native")]
pub struct FitConfig {
    /// The trainer's configuration, checked.
    pub cfg: Config,
}

/// `"mae"` / `"loss"`.
fn metric_name(m: Metric) -> &'static str {
    match m {
        Metric::Mae => "mae",
        Metric::Loss => "loss",
    }
}

/// `"heatmap"` / `"l1"`, the names `--head` takes.
pub fn kind_name(k: HeadKind) -> &'static str {
    match k {
        HeadKind::Heatmap => "heatmap",
        HeadKind::Regression => "l1",
    }
}

/// The head kind named `name` (the argument `what`).
pub fn kind_of(what: &str, name: &str) -> PyResult<HeadKind> {
    match name {
        "heatmap" => Ok(HeadKind::Heatmap),
        "l1" => Ok(HeadKind::Regression),
        other => Err(error::error(format!(
            "{what} {other:?}: expected \"heatmap\" or \"l1\""
        ))),
    }
}

/// Calls the macro `$m` with the settings whose Python value is their Rust value as it is.
macro_rules! plain_fields {
    ($m:ident) => {
        $m!(
            steps,
            batch,
            lr,
            lr_end,
            warmup,
            weight_decay,
            trans_grid,
            rot_grid,
            sigma,
            pad,
            hidden,
            blocks,
            trans_hidden,
            rot_hidden,
            standardize,
            fraction,
            val_fraction,
            seed,
            eval_every,
            quiet,
            checkpoint,
            checkpoint_every,
            resume,
            patience,
            save_at,
            snapshot
        )
    };
}

/// Sets the field `key` of `c` to `v` (a `trainer fit` flag under its Python name).
fn set(c: &mut Config, key: &str, v: &Bound<'_, PyAny>) -> PyResult<()> {
    let bad = |e: PyErr| error::error(format!("{key}: {e}"));
    macro_rules! plain {
        ($($f:ident),*) => {
            match key {
                $(stringify!($f) => {
                    c.$f = v.extract().map_err(bad)?;
                    return Ok(());
                })*
                _ => {}
            }
        };
    }
    plain_fields!(plain);
    let text = || -> PyResult<String> { v.extract().map_err(bad) };
    match key {
        "head" => c.kind = kind_of("head", &text()?)?,
        "schedule" => c.schedule = text()?.parse::<Schedule>().map_err(error::error)?,
        "metric" => {
            c.metric = match text()?.as_str() {
                "mae" => Metric::Mae,
                "loss" => Metric::Loss,
                other => {
                    return Err(error::error(format!(
                        "metric {other:?}: expected \"mae\" or \"loss\""
                    )))
                }
            }
        }
        "layout" => {
            let l = text()?;
            c.layout = Some(
                l.parse::<ActionLayout>()
                    .map_err(|e| error::core(&format!("layout {l:?}"), e))?,
            );
        }
        "gripper" => {
            let (open, close): (f32, f32) = v.extract().map_err(bad)?;
            let g = GripperMap { open, close };
            g.validate()
                .map_err(|e| error::core(&format!("gripper {open},{close}"), e))?;
            c.gripper = Some(g);
        }
        other => return Err(error::error(format!("{other}: no such setting"))),
    }
    Ok(())
}

#[pymethods]
impl FitConfig {
    /// The configuration of `preset` (`cpu`, `oft`, `pi05`, `metaworld`: the trainer's
    /// presets) with `settings` over it, named as `trainer fit`'s flags (`steps`, `lr_end`,
    /// `trans_grid=(48, 48, 24)`, `schedule="cosine"`, `metric="loss"`, `layout="xyz g"`,
    /// `gripper=(-1, 1)`, `save_at=[...]`, `snapshot` = the weights path snapshots are named
    /// after, ...); a None setting is skipped. Checked as `trainer fit` checks it. An explicit
    /// `lr` without `lr_end` under the constant schedule sets both, as `trainer fit --lr` does.
    #[new]
    #[pyo3(signature = (preset = "cpu", **settings))]
    fn new(preset: &str, settings: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let p = preset.parse::<Preset>().map_err(error::error)?;
        let mut cfg = Config::preset(p);
        let (mut lr, mut lr_end) = (None, false);
        for (k, v) in settings.into_iter().flat_map(|d| d.iter()) {
            if v.is_none() {
                continue;
            }
            let key: String = k.extract()?;
            lr_end |= key == "lr_end";
            if key == "lr" {
                lr = Some(
                    v.extract::<f32>()
                        .map_err(|e| error::error(format!("lr: {e}")))?,
                );
            }
            set(&mut cfg, &key, &v)?;
        }
        // After every setting: the schedule decides whether the end rate follows.
        if let (Some(lr), false) = (lr, lr_end) {
            cfg.set_lr(lr);
        }
        cfg.check().map_err(|e| error::error(e.to_string()))?;
        Ok(FitConfig { cfg })
    }

    /// Every setting: the names `FitConfig(...)` takes, text forms for the enums.
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.cfg;
        let d = PyDict::new(py);
        macro_rules! put {
            ($($f:ident),*) => { $(d.set_item(stringify!($f), c.$f.clone())?;)* };
        }
        plain_fields!(put);
        d.set_item("head", kind_name(c.kind))?;
        d.set_item("schedule", c.schedule.to_string())?;
        d.set_item("metric", metric_name(c.metric))?;
        d.set_item("layout", c.layout.map(|l| l.to_string()))?;
        d.set_item("gripper", c.gripper.map(|g| (g.open, g.close)))?;
        Ok(d)
    }

    /// One setting by name (see `as_dict`).
    fn __getattr__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        match self.as_dict(py)?.get_item(name)? {
            Some(v) => Ok(v),
            None => Err(pyo3::exceptions::PyAttributeError::new_err(format!(
                "FitConfig has no setting {name:?}"
            ))),
        }
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!("FitConfig({})", self.as_dict(py)?.repr()?))
    }

    /// The learning rate of step `step` (0-based): `trainer fit`'s schedule.
    fn learning_rate(&self, step: usize) -> f32 {
        let c = &self.cfg;
        learning_rate(c.schedule, c.lr, c.lr_end, c.warmup, step, c.steps)
    }

    /// Whether the validation after `done` steps is one the budget rule reads.
    fn is_rule_step(&self, done: usize) -> bool {
        self.cfg.is_rule_step(done)
    }

    /// Whether a fit validates after `done` steps: at the rule's steps and after the last.
    fn validates_after(&self, done: usize) -> bool {
        self.cfg.validates_after(done)
    }

    /// Whether a fit whose budget rule is `stopping` trains step `step` (0-based): all `steps`
    /// until the rule fires, then only as far as the last `save_at` snapshot.
    fn trains(&self, stopping: PyRef<'_, Stopping>, step: usize) -> bool {
        self.cfg.trains(&stopping.state, step)
    }

    /// The weights a fit keeps: the budget rule's best (`patience` > 0, once it has
    /// validated), else `last`.
    fn kept_params<'py>(
        &self,
        py: Python<'py>,
        stopping: PyRef<'_, Stopping>,
        last: PyReadonlyArray1<'_, f32>,
    ) -> Bound<'py, PyArray1<f32>> {
        let last = last.as_array().to_vec();
        let kept = actionmap_trainer::train::kept_params(&self.cfg, &stopping.state, &last);
        PyArray1::from_slice(py, kept)
    }

    /// The step whose weights a fit of `done` steps keeps under the budget rule's state
    /// `stopping`, and why: `(step, reason)`, as `trainer fit` says it.
    fn kept(&self, stopping: PyRef<'_, Stopping>, done: usize) -> (usize, String) {
        actionmap_trainer::train::kept(&self.cfg, &stopping.state, done)
    }
}

/// The weights path `--save-at` writes after `step` steps of a fit whose output is `head`:
/// `NAME.stepSTEP.EXT` beside it.
#[pyfunction]
pub fn snapshot_path(head: PathBuf, step: usize) -> PathBuf {
    actionmap_trainer::checkpoint::snapshot_path(&head, step)
}

/// The presets: name -> what each sets.
pub fn presets() -> Vec<(&'static str, &'static str)> {
    Preset::ALL.iter().map(|p| (p.name(), p.about())).collect()
}
