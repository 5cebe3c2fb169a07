//! Reading and writing weights files from the host: the whole file in one 4-byte-aligned buffer
//! (the core parses it in place), writes atomic (temporary file, fsync, rename).
//!
//! The host crate of the workspace restructuring will own this job; until it lands this is the
//! Python package's minimal copy, used only by [`crate::head`].

use std::io::Write;
use std::path::Path;

use actionmap_core::{format, HeadSpec};

/// A parsed weights file: its spec and its parameters, kept in the file's own aligned buffer.
pub struct Loaded {
    /// The header.
    pub spec: HeadSpec,
    /// The whole file as f32 words; the parameters are `words[start..]`.
    pub words: Vec<f32>,
    /// Where the payload starts, in f32 words.
    pub start: usize,
}

/// What went wrong, as a message naming the file.
pub type Error = String;

/// Parses `bytes` (any alignment) after copying them into an aligned buffer once.
pub fn parse(bytes: &[u8], name: &str) -> Result<Loaded, Error> {
    let mut words = vec![0f32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<f32, u8>(&mut words)
        .get_mut(..bytes.len())
        .ok_or_else(|| format!("{name}: buffer"))?
        .copy_from_slice(bytes);
    let aligned = bytemuck::cast_slice::<f32, u8>(&words)
        .get(..bytes.len())
        .ok_or_else(|| format!("{name}: buffer"))?;
    let file = format::parse(aligned).map_err(|e| format!("{name}: {e}"))?;
    // The payload is the file's tail, at a multiple of 64 bytes.
    let start = (bytes.len() - 4 * file.params.len()) / 4;
    let spec = file.spec;
    Ok(Loaded { spec, words, start })
}

/// Reads and parses the weights file at `path`.
pub fn read(path: &Path) -> Result<Loaded, Error> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| format!("{name}: {e}"))?;
    parse(&bytes, &name)
}

/// The file's bytes for `spec` and `params`.
pub fn encode(spec: &HeadSpec, params: &[f32]) -> Result<Vec<u8>, Error> {
    let prelude = format::prelude(spec, params).map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(prelude.as_bytes().len() + 4 * params.len());
    out.extend_from_slice(prelude.as_bytes());
    out.extend_from_slice(format::payload_bytes(params));
    Ok(out)
}

/// Writes `spec` and `params` at `path` so that a crash leaves the old file or the new one.
pub fn write(path: &Path, spec: &HeadSpec, params: &[f32]) -> Result<(), Error> {
    let name = path.display().to_string();
    let prelude = format::prelude(spec, params).map_err(|e| format!("{name}: {e}"))?;
    let io = |e: std::io::Error| format!("{name}: {e}");
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
    w.write_all(prelude.as_bytes()).map_err(io)?;
    w.write_all(format::payload_bytes(params)).map_err(io)?;
    let f = w.into_inner().map_err(|e| io(e.into_error()))?;
    f.sync_all().map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
