//! `Stopping`: the trainer's budget rule (`trainer::stopping`) for a training loop in Python.
//! It observes validations and says improved / wait / stop, keeps the best weights, and its
//! whole state goes into a checkpoint and back.

use actionmap_trainer::stopping::{Stopping as Rule, Validation, Verdict};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::config::FitConfig;
use crate::error;

/// The budget rule's state: every validation so far, the best one and its weights.
#[pyclass(module = "actionmap._native")]
#[derive(Default)]
pub struct Stopping {
    /// The trainer's rule.
    pub state: Rule,
}

fn validation_dict<'py>(py: Python<'py>, v: &Validation) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("step", v.step)?;
    d.set_item("loss", v.loss)?;
    d.set_item("mae", v.mae)?;
    Ok(d)
}

#[pymethods]
impl Stopping {
    /// A rule that has seen no validation.
    #[new]
    fn new() -> Self {
        Stopping::default()
    }

    /// Records the validation after `step` steps (mean `loss`, spatial `mae`) under `cfg`'s
    /// metric and patience, keeping `params` if it is a new best (None keeps no weights: a
    /// process that will not write the result). Returns `"improved"`, `"wait"` or `"stop"`.
    #[pyo3(signature = (cfg, step, loss, mae, params = None))]
    fn observe(
        &mut self,
        cfg: PyRef<'_, FitConfig>,
        step: usize,
        loss: f64,
        mae: f64,
        params: Option<PyReadonlyArray1<'_, f32>>,
    ) -> PyResult<&'static str> {
        let v = Validation { step, loss, mae };
        let owned;
        let params: &[f32] = match &params {
            None => &[],
            Some(p) => match p.as_slice() {
                Ok(s) => s,
                Err(_) => {
                    owned = p.as_array().to_vec();
                    &owned
                }
            },
        };
        let c = &cfg.cfg;
        Ok(match self.state.observe(v, params, c.metric, c.patience) {
            Verdict::Improved => "improved",
            Verdict::Wait => "wait",
            Verdict::Stop => "stop",
        })
    }

    /// Every validation so far: dicts of `step`, `loss`, `mae`.
    #[getter]
    fn history<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.state
            .history
            .iter()
            .map(|v| validation_dict(py, v))
            .collect()
    }

    /// Index into `history` of the best validation, or None.
    #[getter]
    fn best(&self) -> Option<usize> {
        self.state.best
    }

    /// The best validation, or None.
    #[getter]
    fn best_validation<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.state
            .best_validation()
            .map(|v| validation_dict(py, &v))
            .transpose()
    }

    /// The weights kept at the best validation, or None.
    #[getter]
    fn best_params<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f32>>> {
        let p = &self.state.best_params;
        (!p.is_empty()).then(|| PyArray1::from_slice(py, p))
    }

    /// Whether the rule has stopped the run.
    #[getter]
    fn stopped(&self) -> bool {
        self.state.stopped
    }

    /// Validations since the best one.
    #[getter]
    fn since_best(&self) -> usize {
        self.state.since_best()
    }

    /// The whole state, for a checkpoint: `history` (`(step, loss, mae)` tuples), `best`,
    /// `best_params` (float32 array or None) and `stopped`.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.state;
        let d = PyDict::new(py);
        let history: Vec<(usize, f64, f64)> =
            s.history.iter().map(|v| (v.step, v.loss, v.mae)).collect();
        d.set_item("history", history)?;
        d.set_item("best", s.best)?;
        d.set_item("best_params", self.best_params(py))?;
        d.set_item("stopped", s.stopped)?;
        Ok(d)
    }

    /// The rule from a `state()` dict, checked for consistency.
    #[staticmethod]
    #[pyo3(signature = (history, best, best_params, stopped))]
    fn from_state(
        history: Vec<(usize, f64, f64)>,
        best: Option<usize>,
        best_params: Option<PyReadonlyArray1<'_, f32>>,
        stopped: bool,
    ) -> PyResult<Self> {
        if best.is_some_and(|b| b >= history.len()) {
            return Err(error::error(format!(
                "budget rule state: best validation {best:?} of {} validations",
                history.len()
            )));
        }
        let best_params = best_params.map_or_else(Vec::new, |p| p.as_array().to_vec());
        Ok(Stopping {
            state: Rule {
                history: history
                    .into_iter()
                    .map(|(step, loss, mae)| Validation { step, loss, mae })
                    .collect(),
                best,
                best_params,
                stopped,
            },
        })
    }
}
