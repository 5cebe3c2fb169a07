//! The one error type of the crate.
//!
//! Every fallible function returns [`Error`]; each variant names what was wrong and where, so a
//! controller can log it without a formatter that allocates.
//!
//! ```
//! use actionmap_core::{Axis, Error};
//! let err = Axis::new(1.0, -1.0, 8).unwrap_err();
//! assert!(matches!(err, Error::InvalidAxis { .. }));
//! assert_eq!(err.to_string(), "invalid grid axis: lo 1 must be below hi -1 and n 8 in 1..=256");
//! ```

use core::fmt;

/// What part of a weights file or call a size mismatch is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum What {
    /// Logits of a heatmap branch (which one is not known at that level).
    Logits,
    /// Translation-branch logits.
    Translation,
    /// Rotation-branch logits.
    Rotation,
    /// Gripper logits.
    Gripper,
    /// Head input features.
    Features,
    /// A scratch buffer supplied by the caller.
    Scratch,
    /// An output buffer supplied by the caller.
    Output,
    /// Action vector (robot or normalized units).
    Action,
    /// Target distribution.
    Target,
    /// The weights payload.
    Payload,
}

impl fmt::Display for What {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            What::Logits => "logits",
            What::Translation => "translation logits",
            What::Rotation => "rotation logits",
            What::Gripper => "gripper logits",
            What::Features => "features",
            What::Scratch => "scratch buffer",
            What::Output => "output buffer",
            What::Action => "action",
            What::Target => "target",
            What::Payload => "weights payload",
        })
    }
}

/// Everything that can go wrong in `actionmap-core`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// A grid axis with `lo >= hi`, a non-finite bound or a bin count out of range.
    InvalidAxis {
        /// Lower bound given.
        lo: f32,
        /// Upper bound given.
        hi: f32,
        /// Bin count given.
        n: usize,
    },
    /// A buffer has the wrong number of elements.
    Length {
        /// Which buffer.
        what: What,
        /// Elements expected.
        expected: usize,
        /// Elements given.
        actual: usize,
    },
    /// A NaN or infinity where a finite number is required.
    NonFinite {
        /// Which buffer.
        what: What,
        /// First offending element.
        index: usize,
    },
    /// A parameter outside its valid range (sigma, temperature, pad, k, ...).
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Value given.
        value: f32,
    },
    /// `k` larger than the top-k buffer's capacity or the number of bins.
    TopKTooLarge {
        /// Requested k.
        k: usize,
        /// Largest k possible here.
        max: usize,
    },
    /// A decoder text form such as `topk:10:1.0` that does not parse.
    DecoderText,
    /// An action layout text such as `xyz rpy g` that does not parse or does not fit.
    LayoutText,
    /// A weights file that ends before the named part.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        available: usize,
    },
    /// A weights file that does not start with the ActionMap magic.
    BadMagic,
    /// A weights file of a format version this crate does not read.
    UnsupportedVersion {
        /// Version found.
        found: u16,
    },
    /// The checksum over header and payload does not match.
    Checksum {
        /// CRC stored in the file.
        stored: u32,
        /// CRC computed over the bytes.
        computed: u32,
    },
    /// The postcard header does not decode.
    Header,
    /// The header's layer shapes do not add up with the payload or the grids.
    Shape {
        /// Which tensor or check failed.
        what: &'static str,
    },
    /// A size beyond what this crate accepts (protects against absurd headers).
    TooLarge {
        /// What was too large.
        what: &'static str,
        /// Its value.
        value: usize,
        /// The limit.
        limit: usize,
    },
    /// The payload is not 4-byte aligned in memory, so it cannot be borrowed as `f32`.
    Misaligned,
    /// An output buffer is too small to hold the encoded file.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
}

impl Error {
    /// A branch-agnostic error relabeled with the branch it came from (`what`).
    pub fn in_branch(self, what: What) -> Error {
        match self {
            Error::Length {
                expected, actual, ..
            } => Error::Length {
                what,
                expected,
                actual,
            },
            Error::NonFinite { index, .. } => Error::NonFinite { what, index },
            e => e,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::InvalidAxis { lo, hi, n } => write!(
                f,
                "invalid grid axis: lo {lo} must be below hi {hi} and n {n} in 1..={}",
                crate::grid::MAX_AXIS_BINS
            ),
            Error::Length { what, expected, actual } => {
                write!(f, "{what}: expected {expected} elements, got {actual}")
            }
            Error::NonFinite { what, index } => {
                write!(f, "{what}: non-finite value at index {index}")
            }
            Error::InvalidParameter { name, value } => {
                write!(f, "invalid parameter {name} = {value}")
            }
            Error::TopKTooLarge { k, max } => write!(f, "top-k: k = {k} exceeds the maximum {max}"),
            Error::DecoderText => f.write_str(
                "decoder spec must be topk:K[:T], softargmax[:T], mean:K, argmax, mode:K:R[:T] or \
                 chain:K:R:S[:T][:carry|:ensemble] (soft ones optionally :fast)",
            ),
            Error::LayoutText => f.write_str(
                "action layout must list xyz once, optionally rpy and g, e.g. \"xyz rpy g\"",
            ),
            Error::Truncated { needed, available } => {
                write!(f, "weights file truncated: need {needed} bytes, have {available}")
            }
            Error::BadMagic => f.write_str("not an ActionMap weights file (bad magic)"),
            Error::UnsupportedVersion { found } => {
                write!(f, "unsupported weights format version {found}")
            }
            Error::Checksum { stored, computed } => write!(
                f,
                "weights file checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            Error::Header => f.write_str("weights file header does not decode"),
            Error::Shape { what } => write!(f, "weights file shapes do not add up: {what}"),
            Error::TooLarge { what, value, limit } => {
                write!(f, "{what} = {value} exceeds the limit {limit}")
            }
            Error::Misaligned => f.write_str(
                "weights payload is not 4-byte aligned in memory; align the buffer (e.g. an aligned include_bytes! wrapper)",
            ),
            Error::BufferTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} bytes needed")
            }
        }
    }
}

impl core::error::Error for Error {}

/// Result alias of the crate.
pub type Result<T> = core::result::Result<T, Error>;
