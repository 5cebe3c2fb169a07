//! `Sampler`: the trainer's batch order (`trainer::sampler`), so a loop in Python draws the
//! batches `trainer fit` draws for the same training samples and seed.

use actionmap_core::synth::Rng;
use actionmap_trainer::sampler::{same_samples, Sampler as Order};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error;

/// Seeded epochs over the training samples, reshuffled whenever one runs out.
#[pyclass(module = "actionmap._native")]
pub struct Sampler {
    order: Order,
}

fn indices(a: &PyReadonlyArray1<'_, i64>, what: &str) -> PyResult<Vec<usize>> {
    a.as_array()
        .iter()
        .map(|&i| {
            usize::try_from(i)
                .map_err(|_| error::error(format!("{what}: negative sample index {i}")))
        })
        .collect()
}

#[pymethods]
impl Sampler {
    /// A fresh sampler over the training samples `train` for the fit seeded `seed`.
    #[new]
    fn new(train: PyReadonlyArray1<'_, i64>, seed: u64) -> PyResult<Self> {
        Ok(Sampler {
            order: Order::new(indices(&train, "train")?, seed),
        })
    }

    /// The next `batch` samples (all of them once if there are fewer), int64.
    fn next<'py>(&mut self, py: Python<'py>, batch: usize) -> Bound<'py, PyArray1<i64>> {
        let idx: Vec<i64> = self
            .order
            .next(batch)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        PyArray1::from_vec(py, idx)
    }

    /// The whole state, for a checkpoint: `order` (int64 array), `cursor`, `rng`.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let order: Vec<i64> = self.order.order.iter().map(|&i| i as i64).collect();
        d.set_item("order", PyArray1::from_vec(py, order))?;
        d.set_item("cursor", self.order.cursor)?;
        d.set_item("rng", self.order.rng.state())?;
        Ok(d)
    }

    /// The sampler from a `state()` dict.
    #[staticmethod]
    fn from_state(order: PyReadonlyArray1<'_, i64>, cursor: usize, rng: u64) -> PyResult<Self> {
        let order = indices(&order, "order")?;
        if cursor > order.len() {
            return Err(error::error(format!(
                "sampler state: cursor {cursor} past the {} samples",
                order.len()
            )));
        }
        Ok(Sampler {
            order: Order {
                order,
                cursor,
                rng: Rng::new(rng),
            },
        })
    }

    /// Whether this sampler's epochs are over exactly the training samples `train` (a resumed
    /// run checks its checkpoint's sampler against the split).
    fn draws_from(&self, train: PyReadonlyArray1<'_, i64>) -> PyResult<bool> {
        Ok(same_samples(&self.order.order, &indices(&train, "train")?))
    }

    /// Training samples per epoch.
    fn __len__(&self) -> usize {
        self.order.order.len()
    }
}
