//! What can go wrong: with one client's message ([`RequestError`], sent back to that client as a
//! text frame) or with the server itself ([`ServeError`]).

use std::io;
use std::path::PathBuf;

/// A message the server cannot answer with actions; its text is what the client receives.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// A text frame where a binary msgpack message belongs.
    #[error("expected a binary msgpack message, got a text frame")]
    TextFrame,
    /// A message above the `--max-message-bytes` limit.
    #[error("message of {size} bytes exceeds the limit of {limit} bytes (--max-message-bytes)")]
    TooLarge {
        /// Bytes received.
        size: usize,
        /// The limit.
        limit: usize,
    },
    /// A message so far above the limit that it is refused unread and the connection closed.
    #[error(
        "message of {size} bytes exceeds {limit} bytes ({}x --max-message-bytes); a message that \
         large is not read, so the server closes this connection",
        crate::server::HARD_LIMIT_FACTOR
    )]
    Oversized {
        /// Bytes announced by the frame header.
        size: usize,
        /// The hard limit.
        limit: usize,
    },
    /// Bytes that do not decode as msgpack.
    #[error("message is not msgpack: {problem} (at byte {offset})")]
    Malformed {
        /// Where the reader stopped.
        offset: usize,
        /// What it found there.
        problem: &'static str,
    },
    /// Bytes left over after one complete msgpack value.
    #[error("message has {0} bytes after its msgpack value")]
    TrailingBytes(usize),
    /// An observation that is not a map.
    #[error("observation must be a msgpack map, got {0}")]
    NotMap(&'static str),
    /// The observation lacks the features key.
    #[error("observation has no key {key:?} (it has {present}); the server reads --obs-key {key}")]
    MissingKey {
        /// The key looked for.
        key: String,
        /// The keys the observation has.
        present: String,
    },
    /// The features are not a numpy array.
    #[error("{key:?} must be a numpy array (a msgpack-numpy map with __ndarray__), got {got}")]
    NotNdarray {
        /// The features key.
        key: String,
        /// What was found instead.
        got: &'static str,
    },
    /// A msgpack-numpy map with a missing or mistyped field.
    #[error("{key:?}: ndarray field {field:?} {problem}")]
    BadNdarray {
        /// The features key.
        key: String,
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// An element type the head cannot take.
    #[error(
        "{key:?}: dtype {dtype:?} is not supported; send float32 (\"<f4\"), float64 (\"<f8\") or float16 (\"<f2\")"
    )]
    Dtype {
        /// The features key.
        key: String,
        /// The dtype sent.
        dtype: String,
    },
    /// Array bytes that do not match the shape and dtype.
    #[error(
        "{key:?}: {actual} data bytes do not hold shape {shape:?} of {itemsize}-byte elements"
    )]
    DataLength {
        /// The features key.
        key: String,
        /// The shape sent.
        shape: Vec<usize>,
        /// Bytes per element.
        itemsize: usize,
        /// Data bytes sent.
        actual: usize,
    },
    /// Features of a shape the head does not take.
    #[error("{key:?}: shape {got:?} does not fit the head, which takes {expected:?} ({layout})")]
    Shape {
        /// The features key.
        key: String,
        /// The shape sent.
        got: Vec<usize>,
        /// The shape the head takes.
        expected: Vec<usize>,
        /// How the head reads features.
        layout: &'static str,
    },
    /// A NaN, an infinity or a value beyond f32's range in the features.
    #[error("{key:?}: value {value:e} at index {index:?} is not a finite float32")]
    NonFinite {
        /// The features key.
        key: String,
        /// Its multi-dimensional index.
        index: Vec<usize>,
        /// The value sent.
        value: f64,
    },
    /// An episode key (`step`, `reset`; see `crate::session`) of the wrong type.
    #[error("{key:?} must be {expected}, got {got}")]
    Marker {
        /// The key.
        key: String,
        /// What it must hold.
        expected: &'static str,
        /// What was found.
        got: &'static str,
    },
    /// The forward pass or the decoder refused the input.
    #[error("inference failed: {0}")]
    Inference(#[from] actionmap_core::Error),
}

/// Why the server could not start or keep running.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The weights file could not be read or is not a weights file.
    #[error(transparent)]
    Weights(#[from] actionmap_host::WeightsError),
    /// The head does not run, or the decoder does not fit it.
    #[error("{path}: {source}")]
    Head {
        /// The weights file.
        path: PathBuf,
        /// What the core found.
        source: actionmap_core::Error,
    },
    /// The listening socket could not be opened.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: String,
        /// The I/O error.
        source: io::Error,
    },
    /// The async runtime or the signal handlers could not be set up.
    #[error("cannot start the server: {0}")]
    Runtime(io::Error),
}
