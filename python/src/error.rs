//! The one exception type: `actionmap.ActionMapError`, a `ValueError` carrying the core's message.

use pyo3::exceptions::PyValueError;
use pyo3::PyErr;

pyo3::create_exception!(
    actionmap,
    ActionMapError,
    PyValueError,
    "Bad input for an ActionMap head, decoder or file; the message names what and where."
);

/// An `ActionMapError` with `msg`.
pub fn error(msg: impl Into<String>) -> PyErr {
    ActionMapError::new_err(msg.into())
}

/// The core's error, prefixed by what it was about (`"logits[3]"`, a file name, ...).
pub fn core(context: &str, e: actionmap_core::Error) -> PyErr {
    if context.is_empty() {
        error(e.to_string())
    } else {
        error(format!("{context}: {e}"))
    }
}

/// `name[i, j, ...]`: the batch position of row `row` within `leading` dimensions.
pub fn at(name: &str, leading: &[usize], row: usize) -> String {
    if leading.is_empty() {
        return name.to_string();
    }
    let mut idx = vec![0; leading.len()];
    let mut rest = row;
    for (i, &n) in leading.iter().enumerate().rev() {
        idx[i] = rest % n.max(1);
        rest /= n.max(1);
    }
    let idx: Vec<String> = idx.iter().map(ToString::to_string).collect();
    format!("{name}[{}]", idx.join(", "))
}
