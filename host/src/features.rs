//! The features file: exported backbone features and action chunks, in safetensors.
//!
//! | tensor | shape | dtype |
//! |---|---|---|
//! | `features` | `[N, T, H]` (per chunk slot) or `[N, H]` (per observation) | f32, bf16, f16 |
//! | `actions` | `[N, T, D]`, robot units | f32 |
//! | `task` (optional) | `[N]` | i64, i32 |
//! | `episode` (optional) | `[N]` | i64, i32 |
//!
//! Metadata keys (all optional): `layout` (`"xyz rpy g"`, `"xyz g"`), `gripper_open`,
//! `gripper_close`. The file is memory-mapped, so batches stream from disk for files larger than
//! RAM; every tensor is checked once on open (presence, dtype, shape, finiteness), and a problem
//! is an error naming the file, the tensor, the index and what is wrong.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use safetensors::tensor::{Dtype, SafeTensors};

/// What can be wrong with a features file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file cannot be opened or mapped.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a readable safetensors file.
    #[error("{path}: not a valid safetensors file: {msg}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        msg: String,
    },
    /// A required tensor is absent.
    #[error("{path}: missing tensor `{tensor}` (expected {expected})")]
    Missing {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        tensor: &'static str,
        /// What was expected.
        expected: &'static str,
    },
    /// A tensor of an unsupported dtype.
    #[error("{path}: tensor `{tensor}` has dtype {found}, expected {expected}")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        tensor: &'static str,
        /// Dtype found.
        found: String,
        /// Dtypes accepted.
        expected: &'static str,
    },
    /// A tensor whose shape does not fit the others.
    #[error("{path}: tensor `{tensor}` has shape {shape:?}, expected {expected}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        tensor: &'static str,
        /// Shape found.
        shape: Vec<usize>,
        /// What was expected.
        expected: String,
    },
    /// A NaN or infinity.
    #[error("{path}: tensor `{tensor}` has a non-finite value {value} at index {index:?}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        tensor: &'static str,
        /// Multi-dimensional index.
        index: Vec<usize>,
        /// The value.
        value: f32,
    },
    /// A metadata entry that does not parse.
    #[error("{path}: metadata `{key}` = {value:?}: {msg}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// Metadata key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        msg: String,
    },
}

/// Element type of the features tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeatureType {
    /// 32-bit float.
    F32,
    /// bfloat16.
    Bf16,
    /// IEEE half.
    F16,
}

impl FeatureType {
    fn size(self) -> usize {
        match self {
            FeatureType::F32 => 4,
            FeatureType::Bf16 | FeatureType::F16 => 2,
        }
    }
}

/// A memory-mapped, validated features file.
pub struct Dataset {
    /// Where it came from.
    pub path: PathBuf,
    mmap: Mmap,
    features: (usize, FeatureType),
    actions: usize,
    /// Samples.
    pub n: usize,
    /// Chunk slots per sample.
    pub t: usize,
    /// Feature width.
    pub h: usize,
    /// Action dimension.
    pub d: usize,
    /// Whether features are per slot (`[N, T, H]`) rather than per observation (`[N, H]`).
    pub per_slot: bool,
    /// Task id per sample (0 when absent).
    pub task: Vec<i64>,
    /// Episode id per sample (the sample index when absent).
    pub episode: Vec<i64>,
    /// The file's metadata.
    pub metadata: BTreeMap<String, String>,
}

fn err_fmt(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (i, &n) in shape.iter().enumerate().rev() {
        idx[i] = flat % n.max(1);
        flat /= n.max(1);
    }
    idx
}

impl Dataset {
    /// Opens and validates `path`.
    pub fn open(path: &Path) -> Result<Dataset, DataError> {
        let io = |source| DataError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io)?;
        let mmap = map(&file).map_err(io)?;
        let (header_len, meta) = SafeTensors::read_metadata(&mmap).map_err(|e| err_fmt(path, e))?;
        let base = 8 + header_len;
        let infos = meta.tensors();
        let p = path.to_path_buf();

        let fi = infos.get("features").ok_or(DataError::Missing {
            path: p.clone(),
            tensor: "features",
            expected: "[N, T, H] or [N, H]",
        })?;
        let ftype = match fi.dtype {
            Dtype::F32 => FeatureType::F32,
            Dtype::BF16 => FeatureType::Bf16,
            Dtype::F16 => FeatureType::F16,
            other => {
                return Err(DataError::Dtype {
                    path: p,
                    tensor: "features",
                    found: format!("{other:?}"),
                    expected: "F32, BF16 or F16",
                })
            }
        };
        let ai = infos.get("actions").ok_or(DataError::Missing {
            path: p.clone(),
            tensor: "actions",
            expected: "[N, T, D] f32",
        })?;
        if ai.dtype != Dtype::F32 {
            return Err(DataError::Dtype {
                path: p,
                tensor: "actions",
                found: format!("{:?}", ai.dtype),
                expected: "F32",
            });
        }
        let [n, t, d] = match ai.shape[..] {
            [n, t, d] if n > 0 && t > 0 && d > 0 => [n, t, d],
            _ => {
                return Err(DataError::Shape {
                    path: p,
                    tensor: "actions",
                    shape: ai.shape.clone(),
                    expected: "[N, T, D] with N, T, D > 0".into(),
                })
            }
        };
        let (per_slot, h) = match fi.shape[..] {
            [fnn, ft, h] if fnn == n && ft == t && h > 0 => (true, h),
            [fnn, h] if fnn == n && h > 0 => (false, h),
            _ => {
                return Err(DataError::Shape {
                    path: p,
                    tensor: "features",
                    shape: fi.shape.clone(),
                    expected: format!(
                        "[{n}, {t}, H] or [{n}, H] to match `actions` [{n}, {t}, {d}]"
                    ),
                })
            }
        };
        let ids = |name: &'static str| -> Result<Option<Vec<i64>>, DataError> {
            let Some(info) = infos.get(name) else {
                return Ok(None);
            };
            if info.shape[..] != [n] {
                return Err(DataError::Shape {
                    path: p.clone(),
                    tensor: name,
                    shape: info.shape.clone(),
                    expected: format!("[{n}]"),
                });
            }
            let bytes = &mmap[base + info.data_offsets.0..base + info.data_offsets.1];
            match info.dtype {
                Dtype::I64 => Ok(Some(
                    bytes
                        .chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
                        .collect(),
                )),
                Dtype::I32 => Ok(Some(
                    bytes
                        .chunks_exact(4)
                        .map(|b| i64::from(i32::from_le_bytes(b.try_into().unwrap_or([0; 4]))))
                        .collect(),
                )),
                other => Err(DataError::Dtype {
                    path: p.clone(),
                    tensor: name,
                    found: format!("{other:?}"),
                    expected: "I64 or I32",
                }),
            }
        };
        let task = ids("task")?.unwrap_or_else(|| vec![0; n]);
        let episode = ids("episode")?.unwrap_or_else(|| (0..n as i64).collect());
        let metadata: BTreeMap<String, String> = meta
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        let ds = Dataset {
            path: p,
            features: (base + fi.data_offsets.0, ftype),
            actions: base + ai.data_offsets.0,
            mmap,
            n,
            t,
            h,
            d,
            per_slot,
            task,
            episode,
            metadata,
        };
        ds.check_finite()?;
        Ok(ds)
    }

    fn check_finite(&self) -> Result<(), DataError> {
        let fshape: Vec<usize> = if self.per_slot {
            vec![self.n, self.t, self.h]
        } else {
            vec![self.n, self.h]
        };
        let per = self.feature_row_len();
        let mut row = vec![0.0; per];
        for i in 0..self.n {
            self.features_of(i, &mut row);
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(DataError::NonFinite {
                    path: self.path.clone(),
                    tensor: "features",
                    index: unravel(i * per + j, &fshape),
                    value: row[j],
                });
            }
        }
        // Streamed from the map: a file larger than memory is checked without a copy.
        let per = self.t * self.d;
        for i in 0..self.n {
            if let Some((j, v)) = self
                .action_values(i)
                .enumerate()
                .find(|(_, v)| !v.is_finite())
            {
                return Err(DataError::NonFinite {
                    path: self.path.clone(),
                    tensor: "actions",
                    index: unravel(i * per + j, &[self.n, self.t, self.d]),
                    value: v,
                });
            }
        }
        Ok(())
    }

    /// Feature elements per sample: `T * H` or `H`.
    pub fn feature_row_len(&self) -> usize {
        if self.per_slot {
            self.t * self.h
        } else {
            self.h
        }
    }

    /// Converts sample `i`'s features to f32 into `out` (`feature_row_len()` elements).
    pub fn features_of(&self, i: usize, out: &mut [f32]) {
        let (start, ty) = self.features;
        let per = self.feature_row_len();
        let bytes = &self.mmap[start + i * per * ty.size()..][..per * ty.size()];
        match ty {
            FeatureType::F32 => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                    *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
            }
            FeatureType::Bf16 => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                    *o = half::bf16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32();
                }
            }
            FeatureType::F16 => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                    *o = half::f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32();
                }
            }
        }
    }

    /// Sample `i`'s action chunk `[T, D]` in robot units.
    pub fn actions_of(&self, i: usize) -> Vec<f32> {
        self.action_values(i).collect()
    }

    /// Sample `i`'s action chunk `[T, D]`, read from the map one value at a time.
    pub fn action_values(&self, i: usize) -> impl Iterator<Item = f32> + '_ {
        let per = self.t * self.d;
        self.mmap[self.actions + i * per * 4..][..per * 4]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// Every action, `[N * T * D]`, copied into memory (a file's worth: for small files).
    pub fn all_actions(&self) -> Vec<f32> {
        self.mmap[self.actions..][..self.n * self.t * self.d * 4]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    /// A metadata value parsed as `T`, if present.
    pub fn meta<T: std::str::FromStr>(&self, key: &'static str) -> Result<Option<T>, DataError>
    where
        T::Err: std::fmt::Display,
    {
        match self.metadata.get(key) {
            None => Ok(None),
            Some(v) => v
                .parse()
                .map(Some)
                .map_err(|e: T::Err| DataError::Metadata {
                    path: self.path.clone(),
                    key,
                    value: v.clone(),
                    msg: e.to_string(),
                }),
        }
    }
}

fn map(file: &File) -> std::io::Result<Mmap> {
    // SAFETY: the mapping is read-only and lives as long as the `Dataset`; a file truncated or
    // rewritten by another process while training is the one case memmap cannot guard against.
    unsafe { Mmap::map(file) }
}
