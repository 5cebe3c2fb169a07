//! `actionmap._native`: the no_std core (`actionmap-core`) as a Python extension module.
//!
//! Every function here is a thin loop over the core's own: the heads, decoders, confidences,
//! normalization and targets are the core's code, applied to each row of a numpy array of any
//! leading batch shape. The core's errors become `actionmap.ActionMapError` with its message,
//! prefixed by the argument and the batch position they came from.

use pyo3::prelude::*;

mod arrays;
mod dataset;
mod decode;
mod error;
mod grid;
mod head;
mod spec;
mod target;

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ActionMapError", m.py().get_type::<error::ActionMapError>())?;
    m.add_class::<grid::Grid>()?;
    m.add_class::<spec::HeadSpec>()?;
    m.add_class::<head::Head>()?;
    m.add_class::<dataset::Dataset>()?;
    m.add_function(wrap_pyfunction!(decode::decode, m)?)?;
    m.add_function(wrap_pyfunction!(decode::confidence, m)?)?;
    m.add_function(wrap_pyfunction!(decode::parse_decoder, m)?)?;
    m.add_function(wrap_pyfunction!(target::blob, m)?)?;
    m.add_function(wrap_pyfunction!(target::soft_cross_entropy, m)?)?;
    m.add_function(wrap_pyfunction!(target::quantiles, m)?)?;
    let ablation: Vec<String> = actionmap_core::ABLATION
        .iter()
        .map(ToString::to_string)
        .collect();
    m.add("ABLATION", ablation)?;
    m.add("FORMAT_VERSION", actionmap_core::format::VERSION)?;
    Ok(())
}
