//! The weights file on disk: read into aligned memory and parsed by the core, written
//! atomically. The byte layout is the core's ([`actionmap_core::format`]).
//!
//! ```
//! use actionmap_core::HeadSpec;
//! use actionmap_host::weights::{self, Weights};
//! let spec = HeadSpec::example()?;
//! let params = vec![0.25f32; spec.param_count()?];
//! let path = std::env::temp_dir().join(format!("actionmap-weights-doc-{}.amap", std::process::id()));
//! weights::write(&path, &spec, &params)?;
//! let back = weights::read(&path)?;
//! assert_eq!(back, Weights { spec, params });
//! # std::fs::remove_file(&path)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use actionmap_core::{format, Head, HeadSpec};

use crate::aligned::AlignedBytes;
use crate::atomic::write_atomic_with;

/// A head's spec and its parameters, owned.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// The header.
    pub spec: HeadSpec,
    /// The parameters, in [`HeadSpec::tensors`] order.
    pub params: Vec<f32>,
}

impl Weights {
    /// The core's view of this head, for its forward pass.
    pub fn head(&self) -> actionmap_core::Result<Head<'_>> {
        Head::new(self.spec.clone(), &self.params)
    }
}

/// What can go wrong reading or writing a weights file.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The core refuses the file's bytes (or, when writing, the spec and parameters).
    #[error("{path}: {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The core's reason.
        #[source]
        source: actionmap_core::Error,
    },
}

/// Reads and checks the weights file at `path`.
pub fn read(path: &Path) -> Result<Weights, WeightsError> {
    let bytes = AlignedBytes::read(path).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = format::parse(&bytes).map_err(|source| WeightsError::Format {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(Weights {
        spec: file.spec,
        params: file.params.to_vec(),
    })
}

/// Writes `spec` and `params` as a weights file at `path`, atomically (see
/// [`crate::atomic`]): a crash leaves the old file or the new one, never a torn one.
pub fn write(path: &Path, spec: &HeadSpec, params: &[f32]) -> Result<(), WeightsError> {
    let prelude = format::prelude(spec, params).map_err(|source| WeightsError::Format {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic_with(path, |f| {
        f.write_all(prelude.as_bytes())?;
        f.write_all(format::payload_bytes(params))
    })
    .map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })
}
