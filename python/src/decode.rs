//! `decode` and `confidence`: every decoder by its text form over a batch of heatmaps.

use std::cell::RefCell;

use actionmap_core::{Decoder, TopK};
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

/// Decodes heatmap logits `[..., bins]` over `grid` into points `[..., 3]` (normalized units).
#[pyfunction]
#[pyo3(signature = (logits, grid, decoder = "topk:10:1.0"))]
pub fn decode<'py>(
    py: Python<'py>,
    logits: &Bound<'py, PyAny>,
    grid: &Grid,
    decoder: &str,
) -> PyResult<F32Array<'py>> {
    let d = parse(decoder)?;
    let z = floats(logits, "logits")?;
    let bins = grid.grid.bins();
    let (leading, rows) = z.rows("logits", bins, "the grid's bins")?;
    let g = grid.grid;
    let values = z.values();
    let out = py.detach(|| {
        with_scratch(|s| {
            let mut out = Vec::with_capacity(rows * 3);
            for (r, row) in values.chunks_exact(bins.max(1)).take(rows).enumerate() {
                let p = d.decode(&g, row, s).map_err(|e| (r, e))?;
                out.extend(p);
            }
            Ok(out)
        })
    });
    let out = out.map_err(|(r, e)| error::core(&error::at("logits", &leading, r), e))?;
    arrays::array(py, out, &arrays::shape(&leading, &[3]))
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
    let d = parse(decoder)?;
    let z = floats(logits, "logits")?;
    let bins = grid.grid.bins();
    let (leading, rows) = z.rows("logits", bins, "the grid's bins")?;
    let g = grid.grid;
    let values = z.values();
    let out = py.detach(|| {
        with_scratch(|s| {
            let (mut peak, mut ent) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
            for (r, row) in values.chunks_exact(bins.max(1)).take(rows).enumerate() {
                let c = d.confidence(&g, row, s).map_err(|e| (r, e))?;
                peak.push(c.peak_mass);
                ent.push(c.entropy);
            }
            Ok((peak, ent))
        })
    });
    let (peak, ent) = out.map_err(|(r, e)| error::core(&error::at("logits", &leading, r), e))?;
    Ok((
        arrays::array(py, peak, &leading)?,
        arrays::array(py, ent, &leading)?,
    ))
}
