//! `decode` and `confidence`: every decoder by its text form over a batch of heatmaps.

use std::cell::RefCell;

use actionmap_core::{Decoder, Grid3, TopK};
use pyo3::prelude::*;

use crate::arrays::{self, floats, F32Array};
use crate::error;
use crate::grid::Grid;

thread_local! {
    /// One top-k scratch per thread (32 KiB), reused across calls.
    static SCRATCH: RefCell<TopK> = const { RefCell::new(TopK::new()) };
}

/// Runs `f` with this thread's top-k scratch.
pub fn with_scratch<T>(f: impl FnOnce(&mut TopK) -> T) -> T {
    SCRATCH.with(|s| f(&mut s.borrow_mut()))
}

/// The decoder of a text form such as `topk:10:1.0`, or an error quoting it.
pub fn parse(spec: &str) -> PyResult<Decoder> {
    spec.parse::<Decoder>()
        .map_err(|e| error::core(&format!("decoder {spec:?}"), e))
}

/// The canonical text form of a decoder spec (`"topk:10"` -> `"topk:10:1.0"`); raises on a bad one.
#[pyfunction]
pub fn parse_decoder(spec: &str) -> PyResult<String> {
    Ok(parse(spec)?.to_string())
}

/// Applies `f` to every `[bins]` row of `logits` over `grid` with the decoder `decoder`, the GIL
/// released; returns the results and the leading shape. A core error names its batch position.
fn each_heatmap<'py, T: Send>(
    py: Python<'py>,
    logits: &Bound<'py, PyAny>,
    grid: &Grid,
    decoder: &str,
    f: impl Fn(&Decoder, &Grid3, &[f32], &mut TopK) -> actionmap_core::Result<T> + Sync,
) -> PyResult<(Vec<T>, Vec<usize>)> {
    let d = parse(decoder)?;
    let z = floats(logits, "logits")?;
    let g = grid.grid;
    let bins = g.bins();
    let (leading, rows) = z.rows("logits", bins, "the grid's bins")?;
    let values = z.values();
    let out = py.detach(|| {
        with_scratch(|s| {
            let rows = values.chunks_exact(bins.max(1)).take(rows);
            rows.enumerate()
                .map(|(r, row)| f(&d, &g, row, s).map_err(|e| (r, e)))
                .collect::<Result<Vec<T>, _>>()
        })
    });
    let out = out.map_err(|(r, e)| error::core(&error::at("logits", &leading, r), e))?;
    Ok((out, leading))
}

/// Decodes heatmap logits `[..., bins]` over `grid` into points `[..., 3]` (normalized units).
#[pyfunction]
#[pyo3(signature = (logits, grid, decoder = "topk:10:1.0"))]
pub fn decode<'py>(
    py: Python<'py>,
    logits: &Bound<'py, PyAny>,
    grid: &Grid,
    decoder: &str,
) -> PyResult<F32Array<'py>> {
    let (points, leading) =
        each_heatmap(py, logits, grid, decoder, |d, g, z, s| d.decode(g, z, s))?;
    let flat = points.into_iter().flatten().collect();
    arrays::array(py, flat, &arrays::shape(&leading, &[3]))
}

/// The decoder's confidence for logits `[..., bins]`: `(peak_mass, entropy)`, each `[...]`.
#[pyfunction]
#[pyo3(signature = (logits, grid, decoder = "topk:10:1.0"))]
pub fn confidence<'py>(
    py: Python<'py>,
    logits: &Bound<'py, PyAny>,
    grid: &Grid,
    decoder: &str,
) -> PyResult<(F32Array<'py>, F32Array<'py>)> {
    let (c, leading) = each_heatmap(py, logits, grid, decoder, |d, g, z, s| {
        d.confidence(g, z, s)
    })?;
    let (peak, ent) = c.iter().map(|c| (c.peak_mass, c.entropy)).unzip();
    Ok((
        arrays::array(py, peak, &leading)?,
        arrays::array(py, ent, &leading)?,
    ))
}
