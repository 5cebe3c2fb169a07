//! Gripper readout: one logit (sign) or two bins (argmax) to an open/close command.
//!
//! The positive class is "closed", the label `gt > midpoint(open, close)` (with the published
//! `open = -1`, `close = +1`, simply `gt > 0`). Conventions differ (LIBERO's raw gripper is
//! -1 open / +1 close and OpenVLA-OFT inverts it), so the two command values are configurable.
//!
//! ```
//! use actionmap_core::GripperMap;
//! let map = GripperMap::default();
//! let g = map.read(&[2.0])?;
//! assert_eq!((g.value, g.closed), (1.0, true));
//! assert!((g.p_close - 0.880_797).abs() < 1e-6);
//! assert_eq!(map.read(&[0.3, -0.1])?.value, -1.0);
//! assert!(map.label(0.6) && !map.label(-1.0));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, What};
use crate::math;

/// The command values sent for an open and a closed gripper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperMap {
    /// Value commanded when the head predicts "open".
    pub open: f32,
    /// Value commanded when the head predicts "closed".
    pub close: f32,
}

impl Default for GripperMap {
    fn default() -> Self {
        GripperMap {
            open: -1.0,
            close: 1.0,
        }
    }
}

/// A decoded gripper command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gripper {
    /// The command value (`open` or `close` of the map).
    pub value: f32,
    /// Predicted probability of "closed".
    pub p_close: f32,
    /// Whether the command is "closed".
    pub closed: bool,
}

impl GripperMap {
    /// Reads one logit (`> 0` is closed) or two bins (`[open, closed]`, argmax; ties are open).
    pub fn read(&self, logits: &[f32]) -> Result<Gripper> {
        math::check_finite(logits, What::Gripper)?;
        let (closed, p_close) = match *logits {
            [z] => (z > 0.0, math::sigmoid(z)),
            [z0, z1] => (z1 > z0, math::sigmoid(z1 - z0)),
            _ => {
                return Err(Error::Length {
                    what: What::Gripper,
                    expected: 1,
                    actual: logits.len(),
                })
            }
        };
        Ok(Gripper {
            value: if closed { self.close } else { self.open },
            p_close,
            closed,
        })
    }

    /// The training label of a raw gripper value: true ("closed") on the close side of the
    /// midpoint between the two command values.
    pub fn label(&self, raw: f32) -> bool {
        let mid = 0.5 * (self.open + self.close);
        if self.close >= self.open {
            raw > mid
        } else {
            raw < mid
        }
    }

    /// Checks that both values are finite and distinct, with a finite difference.
    pub fn validate(&self) -> Result<()> {
        if !self.open.is_finite() {
            return Err(Error::InvalidParameter {
                name: "gripper open",
                value: self.open,
            });
        }
        // `close - open` scales the regression head's p_close: an infinite one makes it NaN.
        if !self.close.is_finite()
            || self.close == self.open
            || !(self.close - self.open).is_finite()
        {
            return Err(Error::InvalidParameter {
                name: "gripper close",
                value: self.close,
            });
        }
        Ok(())
    }
}
