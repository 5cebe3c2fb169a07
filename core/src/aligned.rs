//! Bytes at a 64-byte boundary, so that a weights file can be read in place.
//!
//! [`crate::format::parse`] borrows the payload as `&[f32]`, which needs 4-byte alignment; a
//! `static` byte array has alignment 1. Wrapping it in [`Aligned`] is the allocation-free way to
//! embed a head in a firmware image (the payload itself starts at a multiple of 64 in the file,
//! so a 64-byte-aligned buffer keeps it cache-line aligned too). Host code that reads a file
//! into memory uses the host crate's owned equivalent.
//!
//! ```
//! use actionmap_core::{format, Aligned, HeadSpec};
//! let spec = HeadSpec::example()?;
//! let params = vec![0.5f32; spec.param_count()?];
//! let mut buf = Box::new(Aligned([0u8; 1 << 15]));
//! let len = format::encode_into(&spec, &params, &mut buf.0)?;
//! let file = format::parse(&buf.0[..len])?;
//! assert_eq!(file.params, &params[..]);
//! // In a firmware image:
//! // static HEAD: &Aligned<[u8]> = &Aligned(*include_bytes!("head.amap"));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

/// `B` (usually a byte array) stored at a 64-byte boundary.
#[derive(Debug, PartialEq, Eq)]
#[repr(C, align(64))]
pub struct Aligned<B: ?Sized>(pub B);
