//! numpy arrays in and out: float32 / float16 / bfloat16 (ml_dtypes) of any leading shape.
//!
//! A C-contiguous float32 array is read in place (no copy); float16, bfloat16 and strided arrays
//! are converted to float32 once. Anything else numpy can turn into an array (a list, a CPU
//! torch tensor) goes through `numpy.asarray` first, which is itself zero-copy for CPU tensors.

use half::{bf16, f16};
use numpy::{
    IxDyn, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use crate::error::error;

/// A float32 numpy array handed back to Python.
pub type F32Array<'py> = Bound<'py, PyArrayDyn<f32>>;

enum Data<'py> {
    Borrowed(PyReadonlyArrayDyn<'py, f32>),
    Owned(Vec<f32>),
}

/// A float array read as f32, with its shape.
pub struct Floats<'py> {
    data: Data<'py>,
    shape: Vec<usize>,
}

impl Floats<'_> {
    /// The values in row-major order.
    pub fn values(&self) -> &[f32] {
        match &self.data {
            Data::Borrowed(a) => a.as_slice().unwrap_or_default(),
            Data::Owned(v) => v,
        }
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Splits the shape as `leading + [last]` with `last == n`, or names the mismatch.
    pub fn rows(&self, what: &str, n: usize, unit: &str) -> PyResult<(Vec<usize>, usize)> {
        match self.shape.split_last() {
            Some((&last, leading)) if last == n => Ok((leading.to_vec(), leading.iter().product())),
            _ => Err(error(format!(
                "{what}: shape {:?} must end in {n} ({unit})",
                self.shape
            ))),
        }
    }

    /// Splits the shape as `leading + tail` for a fixed `tail`, or names the mismatch.
    pub fn rows_of(&self, what: &str, tail: &[usize], unit: &str) -> PyResult<(Vec<usize>, usize)> {
        let k = tail.len();
        if self.shape.len() >= k && self.shape[self.shape.len() - k..] == *tail {
            let leading = self.shape[..self.shape.len() - k].to_vec();
            let rows = leading.iter().product();
            return Ok((leading, rows));
        }
        Err(error(format!(
            "{what}: shape {:?} must end in {tail:?} ({unit})",
            self.shape
        )))
    }
}

fn dtype_name(a: &Bound<'_, PyUntypedArray>) -> PyResult<String> {
    a.dtype().getattr("name")?.extract()
}

fn converted<'py, T: numpy::Element + Copy>(
    a: &Bound<'py, PyAny>,
    f: impl Fn(T) -> f32,
) -> PyResult<Vec<f32>> {
    let a = a.cast::<PyArrayDyn<T>>()?.readonly();
    Ok(match a.as_slice() {
        Ok(s) => s.iter().map(|&x| f(x)).collect(),
        Err(_) => a.as_array().iter().map(|&x| f(x)).collect(),
    })
}

/// Reads `obj` as floats; `what` names the argument in errors.
pub fn floats<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Floats<'py>> {
    let py = obj.py();
    let arr = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let a = py.import("numpy")?.call_method1("asarray", (obj,))?;
            a.cast_into::<PyUntypedArray>()
                .map_err(|_| PyTypeError::new_err(format!("{what}: not convertible to an array")))?
        }
    };
    let shape = arr.shape().to_vec();
    let any = arr.as_any();
    // float32 first: the cast checks the dtype without a Python attribute lookup.
    if let Ok(a) = any.cast::<PyArrayDyn<f32>>() {
        let a = a.readonly();
        let data = if a.as_slice().is_ok() {
            Data::Borrowed(a)
        } else {
            Data::Owned(a.as_array().iter().copied().collect())
        };
        return Ok(Floats { data, shape });
    }
    let data = match dtype_name(&arr)?.as_str() {
        "float16" => Data::Owned(converted(any, f16::to_f32)?),
        // Viewed as its bits: the view is zero-copy and needs no bfloat16 dtype on the Rust side.
        "bfloat16" => {
            let bits = any.call_method1("view", ("uint16",))?;
            Data::Owned(converted(&bits, |b: u16| bf16::from_bits(b).to_f32())?)
        }
        other => {
            return Err(PyTypeError::new_err(format!(
                "{what}: dtype {other} is not supported: pass float32, float16 or bfloat16 \
                 (e.g. .astype(numpy.float32))"
            )))
        }
    };
    Ok(Floats { data, shape })
}

/// A float32 array of `shape` holding `data` (moved, not copied).
pub fn array<'py>(py: Python<'py>, data: Vec<f32>, shape: &[usize]) -> PyResult<F32Array<'py>> {
    PyArray1::from_vec(py, data).reshape(IxDyn(shape))
}

/// A bool array of `shape` holding `data`.
pub fn bools<'py>(
    py: Python<'py>,
    data: Vec<bool>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
    PyArray1::from_vec(py, data).reshape(IxDyn(shape))
}

/// `leading + tail` as one shape.
pub fn shape(leading: &[usize], tail: &[usize]) -> Vec<usize> {
    leading.iter().chain(tail).copied().collect()
}
