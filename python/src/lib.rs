//! `actionmap._native`: the no_std core (`actionmap-core`) as a Python extension module, with
//! the trainer's recipe pieces for a training loop in Python.
//!
//! Every function here is a thin loop over the core's own: the heads, decoders, confidences,
//! normalization and targets are the core's code, applied to each row of a numpy array of any
//! leading batch shape. The training configuration and presets, the split, the head spec of a
//! data set, the batch order, the learning-rate schedule, the validation metrics, the budget
//! rule and the fit's summary are `actionmap-trainer`'s (`FitConfig`, `Dataset`, `Sampler`,
//! `Stopping`). The core's errors become `actionmap.ActionMapError` with its message,
//! prefixed by the argument and the batch position they came from.

use pyo3::prelude::*;

mod arrays;
mod config;
mod dataset;
mod decode;
mod error;
mod grid;
mod head;
mod sampler;
mod spec;
mod stopping;
mod target;

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ActionMapError", m.py().get_type::<error::ActionMapError>())?;
    m.add_class::<grid::Grid>()?;
    m.add_class::<spec::HeadSpec>()?;
    m.add_class::<head::Head>()?;
    m.add_class::<dataset::Dataset>()?;
    m.add_class::<config::FitConfig>()?;
    m.add_class::<sampler::Sampler>()?;
    m.add_class::<stopping::Stopping>()?;
    m.add_function(wrap_pyfunction!(config::snapshot_path, m)?)?;
    m.add("PRESETS", config::presets())?;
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
