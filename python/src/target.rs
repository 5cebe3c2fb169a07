//! The Gaussian-blob target (separable), the soft cross-entropy against it, exact quantiles.

use actionmap_core::norm::quantile_sorted;
use actionmap_core::{loss, Blob};
use pyo3::prelude::*;

use crate::arrays::{self, floats, F32Array};
use crate::error;
use crate::grid::Grid;

/// The target's three normalized 1-D factors for points `[..., 3]` (normalized units) with
/// width `sigma`: `([..., nx], [..., ny], [..., nz])`; voxel `(i, j, k)` gets their product.
#[pyfunction]
pub fn blob<'py>(
    py: Python<'py>,
    grid: &Grid,
    points: &Bound<'py, PyAny>,
    sigma: f32,
) -> PyResult<Vec<F32Array<'py>>> {
    let p = floats(points, "points")?;
    let (leading, rows) = p.rows("points", 3, "a 3-D point")?;
    let shape = grid.grid.shape();
    let mut factors: [Vec<f32>; 3] = shape.map(|n| Vec::with_capacity(rows * n));
    for (r, pt) in p.values().chunks_exact(3).take(rows).enumerate() {
        let b = Blob::new(&grid.grid, [pt[0], pt[1], pt[2]], sigma)
            .map_err(|e| error::core(&error::at("points", &leading, r), e))?;
        for (a, f) in factors.iter_mut().enumerate() {
            f.extend_from_slice(b.factor(a));
        }
    }
    factors
        .into_iter()
        .zip(shape)
        .map(|(f, n)| arrays::array(py, f, &arrays::shape(&leading, &[n])))
        .collect()
}

/// The core's soft cross-entropy of logits `[..., bins]` against the targets of points
/// `[..., 3]` (normalized units) with width `sigma`: `[...]`.
#[pyfunction]
pub fn soft_cross_entropy<'py>(
    py: Python<'py>,
    logits: &Bound<'py, PyAny>,
    grid: &Grid,
    points: &Bound<'py, PyAny>,
    sigma: f32,
) -> PyResult<F32Array<'py>> {
    let z = floats(logits, "logits")?;
    let bins = grid.grid.bins();
    let (leading, rows) = z.rows("logits", bins, "the grid's bins")?;
    let p = floats(points, "points")?;
    let (pl, _) = p.rows("points", 3, "a 3-D point")?;
    if pl != leading {
        return Err(error::error(format!(
            "points: leading shape {pl:?} differs from the logits' {leading:?}"
        )));
    }
    let mut out = Vec::with_capacity(rows);
    for (r, (row, pt)) in z
        .values()
        .chunks_exact(bins)
        .zip(p.values().chunks_exact(3))
        .take(rows)
        .enumerate()
    {
        let ce = Blob::new(&grid.grid, [pt[0], pt[1], pt[2]], sigma)
            .and_then(|q| loss::soft_cross_entropy(row, &q))
            .map_err(|e| error::core(&error::at("logits", &leading, r), e))?;
        out.push(ce);
    }
    arrays::array(py, out, &leading)
}

/// Exact per-column 1st and 99th percentiles of `values` `[N, D]` (linear interpolation,
/// numpy's default), as `trainer fit` stores them: `(q01 [D], q99 [D])`.
#[pyfunction]
pub fn quantiles(values: &Bound<'_, PyAny>) -> PyResult<(Vec<f32>, Vec<f32>)> {
    let v = floats(values, "values")?;
    let [n, d] = v.shape()[..] else {
        return Err(error::error(format!(
            "values: shape {:?} must be [N, D]",
            v.shape()
        )));
    };
    if n == 0 || d == 0 {
        return Err(error::error(format!("values: shape [{n}, {d}] is empty")));
    }
    let data = v.values();
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        return Err(error::error(format!(
            "values[{}, {}]: non-finite value {}",
            i / d,
            i % d,
            data[i]
        )));
    }
    let (mut q01, mut q99) = (Vec::with_capacity(d), Vec::with_capacity(d));
    for c in 0..d {
        let mut col: Vec<f32> = data.iter().skip(c).step_by(d).copied().collect();
        col.sort_by(f32::total_cmp);
        q01.push(quantile_sorted(&col, 0.01).unwrap_or(-1.0));
        q99.push(quantile_sorted(&col, 0.99).unwrap_or(1.0));
    }
    Ok((q01, q99))
}
