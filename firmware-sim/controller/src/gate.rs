//! Confidence gating: a step the decoder is unsure of runs slower, or not at all.
//!
//! The confidence of a step is the decoder's peak mass ([`actionmap_core::Confidence`]): the
//! softmax mass of the bins the decoder used, the smallest over the step's heatmap branches.
//!
//! ```
//! use actionmap_controller::{Gate, Verdict};
//! let gate = Gate { hold_below: 0.05, slow_below: 0.2, slow_scale: 0.5 };
//! assert_eq!(gate.assess(0.6), Verdict::Go);
//! assert_eq!(gate.assess(0.1), Verdict::Slow(0.5));
//! assert_eq!(gate.assess(0.01), Verdict::Hold);
//! ```

use crate::error::Error;

/// Confidence thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Below this peak mass the controller holds position (0 disables).
    pub hold_below: f32,
    /// Below this peak mass the step's motion is scaled by `slow_scale` (0 disables).
    pub slow_below: f32,
    /// Speed factor of a slowed step, in `(0, 1]`.
    pub slow_scale: f32,
}

impl Default for Gate {
    fn default() -> Self {
        // The top-10 mass of a trained head's blob (sigma two bins wide) is about 0.1-0.5; a
        // near-uniform heatmap over thousands of bins has well under 0.01.
        Gate {
            hold_below: 0.02,
            slow_below: 0.08,
            slow_scale: 0.5,
        }
    }
}

/// What the gate says about a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Full speed.
    Go,
    /// Scaled speed.
    Slow(f32),
    /// Stop.
    Hold,
}

impl Gate {
    /// Checks `0 <= hold_below <= slow_below <= 1` and `0 < slow_scale <= 1`.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.hold_below.is_finite() && self.hold_below >= 0.0) {
            return Err(Error::Config {
                field: "gate hold_below",
                value: self.hold_below,
            });
        }
        if !(self.slow_below.is_finite()
            && self.slow_below >= self.hold_below
            && self.slow_below <= 1.0)
        {
            return Err(Error::Config {
                field: "gate slow_below",
                value: self.slow_below,
            });
        }
        if !(self.slow_scale > 0.0 && self.slow_scale <= 1.0) {
            return Err(Error::Config {
                field: "gate slow_scale",
                value: self.slow_scale,
            });
        }
        Ok(())
    }

    /// The verdict for a step of peak mass `confidence` (a NaN holds).
    pub fn assess(&self, confidence: f32) -> Verdict {
        if confidence >= self.slow_below {
            Verdict::Go
        } else if confidence >= self.hold_below {
            Verdict::Slow(self.slow_scale)
        } else {
            Verdict::Hold
        }
    }
}
