//! Plain safetensors files of f32 / i64 tensors: written atomically (predictions, logits, the
//! synthetic features file) and read back as checked `[N, cols]` f32 matrices (stored logits).
//!
//! ```
//! use actionmap_host::tensors::{self, Tensor};
//! let path = std::env::temp_dir().join(format!("actionmap-tensors-doc-{}.st", std::process::id()));
//! let z = [0.5f32, 1.0, -2.0, 3.0];
//! tensors::write(&path, &[Tensor::f32("translation", &[2, 2], &z)], &[("decoder", "argmax")])?;
//! let (rows, back) = tensors::read_matrix(&path, "translation", 2, None)?;
//! assert_eq!((rows, &back[..]), (2, &z[..]));
//! # std::fs::remove_file(&path)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::atomic::write_atomic;
use crate::features::DataError;

/// One tensor to write: its name, shape and little-endian data.
#[derive(Debug, Clone)]
pub struct Tensor<'a> {
    name: &'a str,
    shape: Vec<usize>,
    dtype: Dtype,
    bytes: &'a [u8],
}

impl<'a> Tensor<'a> {
    /// An f32 tensor.
    pub fn f32(name: &'a str, shape: &[usize], data: &'a [f32]) -> Tensor<'a> {
        Tensor {
            name,
            shape: shape.to_vec(),
            dtype: Dtype::F32,
            bytes: bytemuck::cast_slice(data),
        }
    }

    /// An i64 tensor.
    pub fn i64(name: &'a str, shape: &[usize], data: &'a [i64]) -> Tensor<'a> {
        Tensor {
            name,
            shape: shape.to_vec(),
            dtype: Dtype::I64,
            bytes: bytemuck::cast_slice(data),
        }
    }
}

/// The file's bytes: `tensors` and the string metadata `meta`.
pub fn serialize(tensors: &[Tensor<'_>], meta: &[(&str, &str)]) -> Result<Vec<u8>, String> {
    let views = tensors
        .iter()
        .map(|t| {
            TensorView::new(t.dtype, t.shape.clone(), t.bytes)
                .map(|v| (t.name.to_string(), v))
                .map_err(|e| format!("tensor `{}`: {e}", t.name))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let meta: HashMap<String, String> = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// Writes `tensors` and `meta` as a safetensors file at `path`, atomically.
pub fn write(path: &Path, tensors: &[Tensor<'_>], meta: &[(&str, &str)]) -> Result<(), DataError> {
    let bytes = serialize(tensors, meta).map_err(|msg| DataError::Format {
        path: path.to_path_buf(),
        msg,
    })?;
    write_atomic(path, &bytes).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Tensor `name` of the safetensors file at `path` as an f32 matrix `[N, cols]` (with
/// `N == rows` when given): returns N and the values. A missing tensor, another dtype or
/// shape, or a NaN / infinity is an error naming the file, the tensor and the index.
pub fn read_matrix(
    path: &Path,
    name: &'static str,
    cols: usize,
    rows: Option<usize>,
) -> Result<(usize, Vec<f32>), DataError> {
    let p = || path.to_path_buf();
    let bytes = std::fs::read(path).map_err(|source| DataError::Io { path: p(), source })?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| DataError::Format {
        path: p(),
        msg: e.to_string(),
    })?;
    let expected = || match rows {
        Some(r) => format!("[{r}, {cols}] f32"),
        None => format!("[N, {cols}] f32"),
    };
    let t = st.tensor(name).map_err(|_| DataError::Missing {
        path: p(),
        tensor: name,
        expected: "an [N, bins] f32 matrix",
    })?;
    if t.dtype() != Dtype::F32 {
        return Err(DataError::Dtype {
            path: p(),
            tensor: name,
            found: format!("{:?}", t.dtype()),
            expected: "F32",
        });
    }
    let n = match *t.shape() {
        [n, c] if c == cols && rows.is_none_or(|r| r == n) => n,
        _ => {
            return Err(DataError::Shape {
                path: p(),
                tensor: name,
                shape: t.shape().to_vec(),
                expected: format!("{} for this head", expected()),
            })
        }
    };
    let v: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(DataError::NonFinite {
            path: p(),
            tensor: name,
            index: vec![i / cols.max(1), i % cols.max(1)],
            value: v[i],
        });
    }
    Ok((n, v))
}
