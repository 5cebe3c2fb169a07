//! `Dataset`: the features file `trainer fit` reads, opened by the host crate (memory-mapped,
//! every tensor checked on open), handed out in batches of rows.

use std::collections::HashMap;
use std::path::PathBuf;

use actionmap_host::Dataset as HostDataset;
use pyo3::prelude::*;

use crate::arrays::{self, F32Array};
use crate::error;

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
