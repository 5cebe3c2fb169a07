//! `Dataset`: the features file `trainer fit` reads, opened by the host crate (memory-mapped,
//! every tensor checked on open), handed out in batches of rows; and what the trainer derives
//! from it: the split, the head spec, the validation metrics and the fit's summary.

use std::collections::HashMap;
use std::path::PathBuf;

use actionmap_host::Dataset as HostDataset;
use actionmap_trainer::model::Model;
use actionmap_trainer::split::Split;
use actionmap_trainer::summary::{Outcome, Summary};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;

use crate::arrays::{self, F32Array};
use crate::config::FitConfig;
use crate::error;
use crate::spec::HeadSpec;
use crate::stopping::Stopping;

/// An int64 array of sample indices.
type Indices<'py> = Bound<'py, PyArray1<i64>>;

fn index_array<'py>(py: Python<'py>, v: &[usize]) -> Indices<'py> {
    PyArray1::from_vec(py, v.iter().map(|&i| i as i64).collect())
}

fn train_error(e: actionmap_trainer::TrainError) -> PyErr {
    error::error(e.to_string())
}

/// A features file: `features` `[N, T, H]` or `[N, H]`, `actions` `[N, T, D]`, optional `task`
/// and `episode` ids; checked on open (presence, dtypes, shapes, finiteness) as `trainer fit`
/// checks it.
#[pyclass(frozen, module = "actionmap._native")]
pub struct Dataset {
    ds: HostDataset,
}

impl Dataset {
    /// The rows as indices below N, or an error naming the first bad one.
    fn rows(&self, rows: Vec<i64>) -> PyResult<Vec<usize>> {
        rows.into_iter()
            .map(|r| {
                usize::try_from(r)
                    .ok()
                    .filter(|&i| i < self.ds.n)
                    .ok_or_else(|| {
                        error::error(format!(
                            "{}: row {r} out of range 0..{}",
                            self.ds.path.display(),
                            self.ds.n
                        ))
                    })
            })
            .collect()
    }
}

#[pymethods]
impl Dataset {
    /// Opens and checks the features file at `path`.
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let ds = py
            .detach(|| HostDataset::open(&path))
            .map_err(|e| error::error(e.to_string()))?;
        Ok(Dataset { ds })
    }

    /// Samples N.
    #[getter]
    fn n(&self) -> usize {
        self.ds.n
    }

    /// Chunk slots T.
    #[getter]
    fn t(&self) -> usize {
        self.ds.t
    }

    /// Feature width H.
    #[getter]
    fn h(&self) -> usize {
        self.ds.h
    }

    /// Action dimension D.
    #[getter]
    fn d(&self) -> usize {
        self.ds.d
    }

    /// Whether features are per slot (`[N, T, H]`) rather than per observation (`[N, H]`).
    #[getter]
    fn per_slot(&self) -> bool {
        self.ds.per_slot
    }

    /// Task id per sample (0 when the file has none).
    #[getter]
    fn task(&self) -> Vec<i64> {
        self.ds.task.clone()
    }

    /// Episode id per sample (the sample index when the file has none).
    #[getter]
    fn episode(&self) -> Vec<i64> {
        self.ds.episode.clone()
    }

    /// The file's metadata.
    #[getter]
    fn metadata(&self) -> HashMap<String, String> {
        self.ds.metadata.clone().into_iter().collect()
    }

    /// The features of `rows` as float32, `[len(rows), T, H]` or `[len(rows), H]`.
    fn features<'py>(&self, py: Python<'py>, rows: Vec<i64>) -> PyResult<F32Array<'py>> {
        let rows = self.rows(rows)?;
        let per = self.ds.feature_row_len();
        let mut out = vec![0.0f32; rows.len() * per];
        for (o, &i) in out.chunks_exact_mut(per.max(1)).zip(&rows) {
            self.ds.features_of(i, o);
        }
        let tail: &[usize] = if self.ds.per_slot {
            &[self.ds.t, self.ds.h]
        } else {
            &[self.ds.h]
        };
        arrays::array(py, out, &arrays::shape(&[rows.len()], tail))
    }

    /// `trainer fit`'s split under `cfg` (`val_fraction`, `fraction`, `seed`): `(train, val)`
    /// sample indices, int64; validation holds out whole episodes, stratified per task.
    fn split<'py>(
        &self,
        py: Python<'py>,
        cfg: PyRef<'_, FitConfig>,
    ) -> (Indices<'py>, Indices<'py>) {
        let c = &cfg.cfg;
        let ds = &self.ds;
        let s = actionmap_trainer::split::split(
            &ds.task,
            &ds.episode,
            c.val_fraction,
            c.fraction,
            c.seed,
        );
        (index_array(py, &s.train), index_array(py, &s.val))
    }

    /// `trainer fit`'s head spec for this file under `cfg`: layout (the setting, else the
    /// file's metadata, else inferred from D), gripper values, exact q01/q99 over the samples
    /// `train`, grids and widths.
    fn build_spec(&self, cfg: PyRef<'_, FitConfig>, train: Vec<i64>) -> PyResult<HeadSpec> {
        let train = self.rows(train)?;
        let spec =
            actionmap_trainer::spec::build_spec(&self.ds, &cfg.cfg, &train).map_err(train_error)?;
        HeadSpec::new(spec)
    }

    /// `trainer fit`'s initial parameters of the head `spec` for `cfg`'s seed, float32 in
    /// `HeadSpec.tensors()` order: its initialization, with the input standardization (a spec
    /// with `input_norm`) from the features of the samples `train`.
    fn init_params<'py>(
        &self,
        py: Python<'py>,
        cfg: PyRef<'_, FitConfig>,
        spec: PyRef<'_, HeadSpec>,
        train: Vec<i64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let train = self.rows(train)?;
        let model = actionmap_trainer::train::initial_model(
            &self.ds,
            spec.spec.clone(),
            cfg.cfg.seed,
            &train,
        )
        .map_err(|e| error::core("spec", e))?;
        Ok(PyArray1::from_vec(py, model.params))
    }

    /// `trainer fit`'s validation of the head `spec` with parameters `params` on `rows` (in
    /// batches of `batch`): `(mean loss, spatial MAE in robot units with the default decoder)`,
    /// the numbers its budget rule watches.
    fn validate(
        &self,
        py: Python<'_>,
        spec: PyRef<'_, HeadSpec>,
        params: PyReadonlyArray1<'_, f32>,
        rows: Vec<i64>,
        batch: usize,
    ) -> PyResult<(f64, f64)> {
        let rows = self.rows(rows)?;
        let model = Model::from_params(spec.spec.clone(), params.as_array().to_vec())
            .map_err(|e| error::core("params", e))?;
        py.detach(|| actionmap_trainer::eval::loss_and_mae(&model, &self.ds, &rows, batch))
            .map_err(train_error)
    }

    /// Writes `trainer fit --summary`'s JSON for a fit on this file with split `(train, val)`
    /// that trained `steps` steps, kept `kept` (`(step, reason)`, from `FitConfig.kept`), ended
    /// with the budget rule `stopping` and wrote `snapshots` (`(step, path)` pairs).
    #[allow(clippy::too_many_arguments)]
    fn write_summary(
        &self,
        path: PathBuf,
        train: Vec<i64>,
        val: Vec<i64>,
        steps: usize,
        kept: (usize, String),
        stopping: PyRef<'_, Stopping>,
        snapshots: Vec<(usize, PathBuf)>,
    ) -> PyResult<()> {
        let split = Split {
            train: self.rows(train)?,
            val: self.rows(val)?,
        };
        let outcome = Outcome {
            steps,
            kept,
            stopping: &stopping.state,
            snapshots: &snapshots,
        };
        Summary::new(&self.ds, &split, outcome)
            .write(&path)
            .map_err(train_error)
    }

    /// The action chunks of `rows` (all rows when None), `[len(rows), T, D]` robot units.
    #[pyo3(signature = (rows = None))]
    fn actions<'py>(&self, py: Python<'py>, rows: Option<Vec<i64>>) -> PyResult<F32Array<'py>> {
        let (out, n) = match rows {
            None => (self.ds.all_actions(), self.ds.n),
            Some(r) => {
                let rows = self.rows(r)?;
                let out = rows.iter().flat_map(|&i| self.ds.actions_of(i)).collect();
                (out, rows.len())
            }
        };
        arrays::array(py, out, &[n, self.ds.t, self.ds.d])
    }
}
