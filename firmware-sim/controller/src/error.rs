//! Errors of building a controller: a bad configuration, a start outside the box, a head the
//! controller cannot serve. Once built, the controller does not fail: bad input becomes an
//! [`crate::Event`].
//!
//! ```
//! use actionmap_controller::{Config, Controller, Error};
//! use actionmap_core::HeadSpec;
//! let mut cfg = Config::default();
//! cfg.step_ticks = 0;
//! let built: Result<Controller<'_, '_>, Error> =
//!     Controller::new(cfg, HeadSpec::example()?, None, &mut [], [0.0; 6]);
//! let err = built.unwrap_err();
//! assert_eq!(err.to_string(), "invalid controller setting step_ticks = 0");
//! # Ok::<(), Error>(())
//! ```

use core::fmt;

/// Everything that can go wrong building a [`crate::Controller`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value out of range.
    Config {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: f32,
    },
    /// The start pose lies outside the workspace box.
    StartOutside {
        /// The axis.
        axis: u8,
        /// Its value.
        value: f32,
        /// The box's lower bound.
        lo: f32,
        /// The box's upper bound.
        hi: f32,
    },
    /// The head's chunk is longer than the controller holds.
    ChunkTooLong {
        /// The head's chunk length.
        chunk: usize,
        /// [`crate::MAX_STEPS`].
        max: usize,
    },
    /// The decoder's k exceeds the controller's top-k scratch.
    TopK {
        /// The decoder's k.
        k: usize,
        /// The scratch capacity `K`.
        max: usize,
    },
    /// The work buffer has the wrong length ([`crate::work_len`]).
    WorkLength {
        /// Elements expected.
        expected: usize,
        /// Elements given.
        actual: usize,
    },
    /// A regression (L1) head: the controller gates on heatmap confidence.
    RegressionHead,
    /// A decoder the controller cannot run, and why.
    Unsupported(&'static str),
    /// The core refused the spec or decoder.
    Core(actionmap_core::Error),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::Config { field, value } => {
                write!(f, "invalid controller setting {field} = {value}")
            }
            Error::StartOutside {
                axis,
                value,
                lo,
                hi,
            } => write!(
                f,
                "start {} = {value} lies outside the workspace box [{lo}, {hi}]",
                crate::Field::Axis(axis)
            ),
            Error::ChunkTooLong { chunk, max } => {
                write!(
                    f,
                    "the head's chunk of {chunk} steps exceeds the controller's {max}"
                )
            }
            Error::TopK { k, max } => {
                write!(
                    f,
                    "decoder k = {k} exceeds the controller's top-k capacity {max}"
                )
            }
            Error::WorkLength { expected, actual } => {
                write!(
                    f,
                    "work buffer has {actual} elements, the head needs {expected}"
                )
            }
            Error::RegressionHead => f.write_str(
                "a regression head has no heatmap confidence to gate on; use a heatmap head",
            ),
            Error::Unsupported(why) => write!(f, "unsupported decoder: {why}"),
            Error::Core(e) => write!(f, "{e}"),
        }
    }
}

impl core::error::Error for Error {}

impl From<actionmap_core::Error> for Error {
    fn from(e: actionmap_core::Error) -> Self {
        Error::Core(e)
    }
}
