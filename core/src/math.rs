//! Numeric kernels shared by the target, loss, decoders and forward pass.
//!
//! Reductions run over eight independent lanes so the compiler can vectorize them and so their
//! rounding does not depend on the input length modulo a chunk. `libm` gives the exact `exp`
//! the trainer agrees with; [`Exp::Fast`] uses micromath's approximation where its speed is worth
//! its accuracy (measured in the decode benchmark).
//!
//! ```
//! use actionmap_core::math::{log_sum_exp, max_finite, Exp};
//! use actionmap_core::error::What;
//! let z = [0.0_f32, 1.0, 2.0];
//! assert_eq!(max_finite(&z, What::Translation)?, 2.0);
//! assert!((log_sum_exp(&z, Exp::Exact) - 2.407_606).abs() < 1e-6);
//! assert!(max_finite(&[0.0, f32::NAN], What::Rotation).is_err());
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, What};

const LANES: usize = 8;

/// Which exponential the soft decoders and the loss use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Exp {
    /// `libm::expf`, correctly rounded to within 1 ulp; the trainer's path.
    #[default]
    Exact,
    /// micromath's fast approximation (a few 1e-3 relative error, several times faster).
    Fast,
}

impl Exp {
    /// `e^x` with this implementation.
    #[inline]
    pub fn exp(self, x: f32) -> f32 {
        match self {
            Exp::Exact => libm::expf(x),
            Exp::Fast => micromath::F32Ext::exp(x),
        }
    }
}

/// The largest element, or `None` if any element is NaN or infinite; `-inf` when empty.
#[inline]
pub fn lane_max(z: &[f32]) -> Option<f32> {
    let mut m = [f32::NEG_INFINITY; LANES];
    // x * 0 is 0 for finite x and NaN otherwise, so one sum flags any non-finite element.
    let mut bad = [0.0f32; LANES];
    let chunks = z.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for ((m, b), &x) in m.iter_mut().zip(bad.iter_mut()).zip(c) {
            *m = if x > *m { x } else { *m };
            *b += x * 0.0;
        }
    }
    for (&x, (m, b)) in tail.iter().zip(m.iter_mut().zip(bad.iter_mut())) {
        *m = if x > *m { x } else { *m };
        *b += x * 0.0;
    }
    if bad.iter().any(|b| *b != 0.0) {
        return None;
    }
    Some(
        m.iter()
            .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a }),
    )
}

/// The largest element, or [`Error::NonFinite`] naming the first NaN or infinity.
/// An empty slice gives `-inf`.
pub fn max_finite(z: &[f32], what: What) -> Result<f32> {
    lane_max(z).ok_or_else(|| first_non_finite(z, what))
}

/// [`Error::NonFinite`] for the first non-finite element of `z` (index 0 if none is).
pub fn first_non_finite(z: &[f32], what: What) -> Error {
    let index = z.iter().position(|x| !x.is_finite()).unwrap_or(0);
    Error::NonFinite { what, index }
}

/// Checks that every element is finite.
pub fn check_finite(z: &[f32], what: What) -> Result<()> {
    max_finite(z, what).map(|_| ())
}

/// Sum of the elements, in eight lanes.
pub fn sum(z: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = z.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    for (a, &x) in acc.iter_mut().zip(tail) {
        *a += x;
    }
    acc.iter().sum()
}

/// Dot product of two equally long slices (extra elements of the longer one are ignored).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let ca = a.chunks_exact(LANES);
    let cb = b.chunks_exact(LANES);
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for ((s, &x), &y) in acc.iter_mut().zip(x).zip(y) {
            *s += x * y;
        }
    }
    for ((s, &x), &y) in acc.iter_mut().zip(ta).zip(tb) {
        *s += x * y;
    }
    acc.iter().sum()
}

/// `ln sum exp(z)`, max-subtracted so large logits do not overflow. Assumes finite input; an
/// empty slice gives `-inf`.
pub fn log_sum_exp(z: &[f32], exp: Exp) -> f32 {
    let m = z
        .iter()
        .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    if m == f32::NEG_INFINITY {
        return m;
    }
    let mut acc = [0.0f32; LANES];
    for c in z.chunks(LANES) {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += exp.exp(x - m);
        }
    }
    m + libm::logf(acc.iter().sum::<f32>())
}

/// The logistic function, stable for large `|x|`.
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + libm::expf(-x))
    } else {
        let e = libm::expf(x);
        e / (1.0 + e)
    }
}
