//! Quantile range normalization and the padded grid range.
//!
//! Each action axis is mapped from robot units by its training-set quantiles,
//! `u = 2 (a - q01) / (q99 - q01) - 1`, and the heatmap grid is laid over
//! `[-1 - pad, 1 + pad]`, with `pad = 2 sigma` by default (the paper's
//! `[q01 - 2 sigma, q99 + 2 sigma]`); `pad = 0` reproduces the released scripts. Values beyond
//! the grid are clamped to it. An axis with `q01 == q99` (a constant dimension) normalizes to 0
//! and maps back to `q01`, so nothing divides by zero.
//!
//! ```
//! use actionmap_core::AxisNorm;
//! let n = AxisNorm::new(-0.5, 1.5)?;
//! assert_eq!(n.normalize(0.5), 0.0);
//! assert_eq!(n.denormalize(n.normalize(1.25)), 1.25);
//! assert_eq!(n.normalize_clamped(9.0, 0.2), 1.2);
//! let flat = AxisNorm::new(0.3, 0.3)?;
//! assert_eq!((flat.normalize(7.0), flat.denormalize(0.9)), (0.0, 0.3));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The paper's default grid padding, in multiples of sigma.
pub const DEFAULT_PAD_SIGMAS: f32 = 2.0;

/// The training-set 1st and 99th percentile of one action axis, in robot units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisNorm {
    /// 1st percentile.
    pub q01: f32,
    /// 99th percentile.
    pub q99: f32,
}

impl AxisNorm {
    /// Stats of one axis; both finite, `q01 <= q99` and `q99 - q01` finite.
    pub fn new(q01: f32, q99: f32) -> Result<Self> {
        if !q01.is_finite() {
            return Err(Error::InvalidParameter {
                name: "q01",
                value: q01,
            });
        }
        if !(q99.is_finite() && q99 >= q01 && (q99 - q01).is_finite()) {
            return Err(Error::InvalidParameter {
                name: "q99",
                value: q99,
            });
        }
        Ok(AxisNorm { q01, q99 })
    }

    /// The identity map, for axes that are not normalized (the gripper).
    pub const IDENTITY: AxisNorm = AxisNorm {
        q01: -1.0,
        q99: 1.0,
    };

    /// Re-checks the invariants (used on deserialized headers).
    pub fn validate(&self) -> Result<()> {
        AxisNorm::new(self.q01, self.q99).map(|_| ())
    }

    fn span(&self) -> f32 {
        self.q99 - self.q01
    }

    /// Robot units to normalized units, not clamped.
    pub fn normalize(&self, a: f32) -> f32 {
        let span = self.span();
        if span > 0.0 {
            2.0 * (a - self.q01) / span - 1.0
        } else {
            0.0
        }
    }

    /// Robot units to normalized units, clamped to the padded grid range `[-1 - pad, 1 + pad]`.
    pub fn normalize_clamped(&self, a: f32, pad: f32) -> f32 {
        self.normalize(a).clamp(-1.0 - pad, 1.0 + pad)
    }

    /// Normalized units back to robot units.
    pub fn denormalize(&self, u: f32) -> f32 {
        let span = self.span();
        if span > 0.0 {
            0.5 * (u + 1.0) * span + self.q01
        } else {
            self.q01
        }
    }
}

/// Where the `q`-quantile of `n` sorted values falls: the rank below it and the fraction of
/// the way to the next rank (numpy's default linear interpolation); `None` for no values or `q`
/// outside `[0, 1]`.
pub fn quantile_rank(n: usize, q: f64) -> Option<(usize, f64)> {
    if !(0.0..=1.0).contains(&q) || n == 0 {
        return None;
    }
    let pos = q * (n - 1) as f64;
    let lo = libm::floor(pos) as usize;
    Some((lo, pos - lo as f64))
}

/// The quantile between the values `a` at its rank below and `b` at the next rank (`a` again
/// when the rank below is the last), `frac` of the way.
pub fn interpolate(a: f32, b: f32, frac: f64) -> f32 {
    let (a, b) = (f64::from(a), f64::from(b));
    (a + (b - a) * frac) as f32
}

/// The `q`-quantile of ascending-sorted data with linear interpolation (numpy's default), or
/// `None` for empty data or `q` outside `[0, 1]`.
pub fn quantile_sorted(sorted: &[f32], q: f64) -> Option<f32> {
    let (lo, frac) = quantile_rank(sorted.len(), q)?;
    let a = *sorted.get(lo)?;
    let b = *sorted.get(lo + 1).unwrap_or(&a);
    Some(interpolate(a, b, frac))
}
