//! PyTorch interop: a head as a `state_dict` in safetensors, and back.
//!
//! [`export_torch`] writes every parameter tensor of [`HeadSpec::tensors`] under its PyTorch
//! name (`trunk.0.weight`, `trans_head.2.bias`, `grip_head.weight`, or OpenVLA-OFT's
//! `model.fc1.weight` ... for a regression head), f32, with its PyTorch shape (Linear weights
//! `[out, in]`, LayerNorm and bias vectors `[n]`), so `module.load_state_dict(load_file(path))`
//! works on the published modules. A heatmap head also gets its bin-center buffers
//! `trans_centers` (and `rot_centers` with rotation), `[bins, 3]` f32 in the grid's row-major flat
//! order. The metadata holds `format = "pt"` and the whole [`HeadSpec`] as JSON under
//! [`SPEC_KEY`], so [`import_torch`] restores the head losslessly.
//!
//! [`import_torch`] also reads a foreign `state_dict` (one saved from PyTorch, without the spec
//! metadata) when given the spec it was trained with; BF16 and F16 tensors are widened to f32.
//! Every problem is an [`TorchError`] naming the file and the tensor.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use actionmap_core::spec::HeadKind;
use actionmap_core::{Grid3, HeadSpec};
use actionmap_host::tensors::{self, Tensor};
use actionmap_host::DataError;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::model::Model;

/// Metadata key holding the head's [`HeadSpec`] as JSON.
pub const SPEC_KEY: &str = "actionmap_spec";
/// Buffer name of the translation bin centers, `[trans_bins, 3]`.
pub const TRANS_CENTERS: &str = "trans_centers";
/// Buffer name of the rotation bin centers, `[rot_bins, 3]`.
pub const ROT_CENTERS: &str = "rot_centers";

/// Largest relative difference accepted between a file's bin centers and the spec's grid
/// (PyTorch's `linspace` rounds a little differently).
const CENTER_TOLERANCE: f32 = 1e-4;

/// What can go wrong exporting or importing a PyTorch `state_dict`.
#[derive(Debug, thiserror::Error)]
pub enum TorchError {
    /// Reading, parsing or writing the file.
    #[error(transparent)]
    File(#[from] DataError),
    /// The head's spec (the model's, or the override) is refused by the core, or the parameters
    /// do not fit it.
    #[error("{path}: invalid head: {source}")]
    Spec {
        /// The file.
        path: PathBuf,
        /// What the core refused.
        source: actionmap_core::Error,
    },
    /// No spec metadata and no override.
    #[error(
        "{path}: no `{SPEC_KEY}` metadata (a foreign state_dict?): pass the head's spec to import it"
    )]
    MissingSpec {
        /// The file.
        path: PathBuf,
    },
    /// The spec metadata does not parse, or describes an invalid head.
    #[error("{path}: metadata `{SPEC_KEY}` is not a valid head spec: {msg}")]
    InvalidSpec {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// An expected tensor is absent.
    #[error("{path}: missing tensor `{tensor}` (expected shape {expected:?})")]
    Missing {
        /// The file.
        path: PathBuf,
        /// PyTorch name.
        tensor: String,
        /// Its shape under the spec.
        expected: Vec<usize>,
    },
    /// A tensor whose shape differs from the spec's.
    #[error("{path}: tensor `{tensor}` has shape {found:?}, expected {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// PyTorch name.
        tensor: String,
        /// Shape under the spec.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor of a dtype other than F32, BF16 or F16.
    #[error("{path}: tensor `{tensor}` has dtype {found}, expected F32, BF16 or F16")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// PyTorch name.
        tensor: String,
        /// Dtype in the file.
        found: String,
    },
    /// Tensors the head does not have (sorted by name).
    #[error("{path}: unexpected tensor(s) {} (not parameters of this head)", quoted(.tensors))]
    Unexpected {
        /// The file.
        path: PathBuf,
        /// Their names.
        tensors: Vec<String>,
    },
    /// A NaN or infinity.
    #[error("{path}: tensor `{tensor}` has a non-finite value {value} at flat index {index}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// PyTorch name.
        tensor: String,
        /// Row-major flat index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A bin-center buffer that disagrees with the spec's grid.
    #[error(
        "{path}: buffer `{tensor}` row {row} is {found:?}, but the spec's grid puts that bin at \
         {expected:?}"
    )]
    Centers {
        /// The file.
        path: PathBuf,
        /// Buffer name.
        tensor: String,
        /// Flat bin index.
        row: usize,
        /// Center under the spec.
        expected: [f32; 3],
        /// Center in the file.
        found: [f32; 3],
    },
}

fn quoted(names: &[String]) -> String {
    names
        .iter()
        .map(|n| format!("`{n}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Bin centers of `grid`, `[bins, 3]` row-major.
fn centers(grid: &Grid3) -> Vec<f32> {
    (0..grid.bins())
        .flat_map(|i| grid.center(i).unwrap_or([f32::NAN; 3]))
        .collect()
}

/// The bin-center buffers a head carries: (name, grid).
fn center_buffers(spec: &HeadSpec) -> Vec<(&'static str, Grid3)> {
    if spec.kind != HeadKind::Heatmap {
        return Vec::new();
    }
    let mut out = vec![(TRANS_CENTERS, spec.trans_grid)];
    if let Some(g) = spec.rot_grid {
        out.push((ROT_CENTERS, g));
    }
    out
}

/// Writes `model` at `path` as a PyTorch `state_dict` in safetensors (see the module docs),
/// atomically (see [`actionmap_host::atomic`]).
pub fn export_torch(model: &Model, path: &Path) -> Result<(), TorchError> {
    let spec_err = |source| TorchError::Spec {
        path: path.to_path_buf(),
        source,
    };
    let spec = &model.spec;
    spec.validate().map_err(spec_err)?;
    let table = spec.tensors().map_err(spec_err)?;
    let expected = spec.param_count().map_err(spec_err)?;
    if model.params.len() != expected {
        return Err(spec_err(actionmap_core::Error::Length {
            what: actionmap_core::error::What::Payload,
            expected,
            actual: model.params.len(),
        }));
    }
    let names: Vec<String> = table.iter().map(|t| t.to_string()).collect();
    let centers: Vec<(&str, Grid3, Vec<f32>)> = center_buffers(spec)
        .into_iter()
        .map(|(name, grid)| (name, grid, centers(&grid)))
        .collect();
    let mut out = Vec::with_capacity(names.len() + centers.len());
    for (t, name) in table.iter().zip(&names) {
        let values = model
            .params
            .get(t.offset..t.offset + t.len())
            .unwrap_or_default();
        check_finite(path, name, values)?;
        out.push(Tensor::f32(name, t.dims(), values));
    }
    for (name, grid, c) in &centers {
        out.push(Tensor::f32(name, &[grid.bins(), 3], c));
    }
    let json = serde_json::to_string(spec).map_err(|e| TorchError::InvalidSpec {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    Ok(tensors::write(
        path,
        &out,
        &[("format", "pt"), (SPEC_KEY, &json)],
    )?)
}

fn check_finite(path: &Path, tensor: &str, values: &[f32]) -> Result<(), TorchError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(TorchError::NonFinite {
            path: path.to_path_buf(),
            tensor: tensor.to_string(),
            index,
            value: values.get(index).copied().unwrap_or(f32::NAN),
        }),
        None => Ok(()),
    }
}

/// Checks a tensor's shape and dtype and appends its values, as f32, to `out`.
fn read_tensor(
    path: &Path,
    name: &str,
    view: &TensorView<'_>,
    expected: &[usize],
    out: &mut Vec<f32>,
) -> Result<(), TorchError> {
    if view.shape() != expected {
        return Err(TorchError::Shape {
            path: path.to_path_buf(),
            tensor: name.to_string(),
            expected: expected.to_vec(),
            found: view.shape().to_vec(),
        });
    }
    let start = out.len();
    let data = view.data();
    match view.dtype() {
        Dtype::F32 => out.extend(
            data.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ),
        Dtype::BF16 => out.extend(
            data.chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()),
        ),
        Dtype::F16 => out.extend(
            data.chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()),
        ),
        other => {
            return Err(TorchError::Dtype {
                path: path.to_path_buf(),
                tensor: name.to_string(),
                found: format!("{other:?}"),
            })
        }
    }
    check_finite(path, name, out.get(start..).unwrap_or_default())
}

/// The spec stored in the file's metadata.
fn spec_from_metadata(
    path: &Path,
    meta: Option<&HashMap<String, String>>,
) -> Result<HeadSpec, TorchError> {
    let json = meta
        .and_then(|m| m.get(SPEC_KEY))
        .ok_or_else(|| TorchError::MissingSpec {
            path: path.to_path_buf(),
        })?;
    let invalid = |msg: String| TorchError::InvalidSpec {
        path: path.to_path_buf(),
        msg,
    };
    let spec: HeadSpec = serde_json::from_str(json).map_err(|e| invalid(e.to_string()))?;
    spec.validate().map_err(|e| invalid(e.to_string()))?;
    Ok(spec)
}

/// Reads a head written by [`export_torch`], or a foreign `state_dict` of the same module with
/// `spec_override` (which, when given, is used instead of the file's metadata).
///
/// Every parameter tensor of the spec must be present with its shape, in F32 (BF16 and F16 are
/// widened), and finite; the bin-center buffers are optional but, when present, must match the
/// spec's grids; any other tensor is an error.
pub fn import_torch(path: &Path, spec_override: Option<HeadSpec>) -> Result<Model, TorchError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format_err = |e: safetensors::SafeTensorError| DataError::Format {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(format_err)?;
    let st = SafeTensors::deserialize(&bytes).map_err(format_err)?;
    let spec = match spec_override {
        Some(spec) => spec,
        None => spec_from_metadata(path, meta.metadata().as_ref())?,
    };
    let spec_err = |source| TorchError::Spec {
        path: path.to_path_buf(),
        source,
    };
    spec.validate().map_err(spec_err)?;
    let tensors = spec.tensors().map_err(spec_err)?;
    let mut params = Vec::with_capacity(spec.param_count().map_err(spec_err)?);
    let mut known = BTreeSet::new();
    for t in &tensors {
        let name = t.to_string();
        let view = st.tensor(&name).map_err(|_| TorchError::Missing {
            path: path.to_path_buf(),
            tensor: name.clone(),
            expected: t.dims().to_vec(),
        })?;
        read_tensor(path, &name, &view, t.dims(), &mut params)?;
        known.insert(name);
    }
    for (name, grid) in center_buffers(&spec) {
        known.insert(name.to_string());
        let Ok(view) = st.tensor(name) else {
            continue;
        };
        let mut found = Vec::with_capacity(grid.bins() * 3);
        read_tensor(path, name, &view, &[grid.bins(), 3], &mut found)?;
        for (row, f) in found.chunks_exact(3).enumerate() {
            let e = grid.center(row).unwrap_or([f32::NAN; 3]);
            let close = e
                .iter()
                .zip(f)
                .all(|(&a, &b)| (a - b).abs() <= CENTER_TOLERANCE * a.abs().max(1.0));
            if !close {
                return Err(TorchError::Centers {
                    path: path.to_path_buf(),
                    tensor: name.to_string(),
                    row,
                    expected: e,
                    found: [f[0], f[1], f[2]],
                });
            }
        }
    }
    let mut unexpected: Vec<String> = st
        .names()
        .into_iter()
        .filter(|n| !known.contains(*n))
        .map(str::to_string)
        .collect();
    if !unexpected.is_empty() {
        unexpected.sort();
        return Err(TorchError::Unexpected {
            path: path.to_path_buf(),
            tensors: unexpected,
        });
    }
    Model::from_params(spec, params).map_err(spec_err)
}
