//! Numeric kernels shared by the target, loss, decoders and forward pass.
//!
//! Reductions run over eight independent lanes so the compiler can vectorize them and so their
//! rounding does not depend on the input length modulo a chunk. `libm` gives the exact `exp`
//! the trainer agrees with; [`Exp::Fast`] uses a branch-free polynomial where its speed is worth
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

/// Lanes of the core's reductions ([`Lanes`], the finiteness probe).
pub const LANES: usize = 8;

/// Which exponential the soft decoders and the loss use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Exp {
    /// `libm::expf`, correctly rounded to within 1 ulp.
    #[default]
    Exact,
    /// [`exp_fast`]: branch-free single-precision `exp`, within 1 ulp of `libm::expf` and
    /// several times faster (measured in the decode benchmark); the training loss's.
    Fast,
}

impl Exp {
    /// `e^x` with this implementation.
    #[inline]
    pub fn exp(self, x: f32) -> f32 {
        match self {
            Exp::Exact => libm::expf(x),
            Exp::Fast => exp_fast(x),
        }
    }
}

/// `e^x` without branches, tables or `f64`: Cephes' `expf` (Cody-Waite reduction
/// `x = n ln 2 + r`, `|r| <= ln 2 / 2`, and a degree-7 polynomial for `e^r`), with `2^n` built
/// from its bits and the ends selected at the last step. At most 1 ulp from `libm::expf` (and
/// 8e-8 relative from the true value) on a sweep of 48 million points of the normal range; `0`
/// below `-87.34` (where `expf` is subnormal, below `1.2e-38`), `inf` above `88.72`, NaN for
/// NaN. Straight-line code, so a loop of it pipelines (and can vectorize), and it needs no
/// double-precision unit (a Cortex-M4F has none, and `libm::expf` computes in `f64`).
///
/// This replaced micromath's `exp` behind [`Exp::Fast`]: on the benchmark machine that one was
/// 1.6x slower than `libm::expf` in the full-grid soft-argmax, with about 1e-3 relative error.
///
/// ```
/// use actionmap_core::math::exp_fast;
/// for x in [-80.0_f32, -3.5, -0.1, 0.0, 0.7, 10.0, 88.0] {
///     let (a, b) = (exp_fast(x), libm::expf(x));
///     assert!((a - b).abs() <= 4e-7 * b, "{x}: {a} vs {b}");
/// }
/// assert_eq!(exp_fast(-100.0), 0.0);
/// assert_eq!(exp_fast(100.0), f32::INFINITY);
/// assert!(exp_fast(f32::NAN).is_nan());
/// ```
#[inline]
pub fn exp_fast(x: f32) -> f32 {
    // 1.5 * 2^23: adding it rounds to an integer, held in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    // ln 2 in two parts, the first exact in few bits, so that n * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4; // 355 / 512
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Clamped so that n stays in [-126, 128]; NaN stays NaN.
    let xc = x.clamp(-87.5, 88.8);
    let rounded = xc * core::f32::consts::LOG2_E + ROUND;
    let n = rounded - ROUND;
    let ni = (rounded.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let er = p * (r * r) + r + 1.0;
    // 2^n as two normal factors, so n = 128 (x up to ln f32::MAX) does not overflow them.
    let half = ni >> 1;
    let pow2 = |e: i32| f32::from_bits((e.wrapping_add(127) as u32).wrapping_shl(23));
    let y = er * pow2(half) * pow2(ni.wrapping_sub(half));
    if x > 88.722_84 {
        f32::INFINITY
    } else if x < -87.336_55 {
        0.0
    } else {
        y
    }
}

/// Per-lane sums of a slice: finite whenever every element is (they can also overflow, which
/// [`all_finite`] then double-checks), so they prove finiteness at the cost of one `add`.
pub(crate) type SumProbe = [f32; LANES];

/// The largest element of `z` (`-inf` when empty) and its [`SumProbe`].
#[inline]
pub(crate) fn max_and_sum(z: &[f32]) -> (f32, SumProbe) {
    let body = z.len() / (2 * LANES) * (2 * LANES);
    let (body, tail) = z.split_at_checked(body).unwrap_or((&[], z));
    let (mut m, mut sums) = max_and_sum_halves(body);
    let mut s = 0.0f32;
    for &x in tail {
        m = if x > m { x } else { m };
        s += x;
    }
    if let Some(s0) = sums.first_mut() {
        *s0 += s;
    }
    (m, sums)
}

/// [`max_and_sum`] of a slice whose length is a multiple of `2 * LANES`.
///
/// Its two halves are scanned side by side: four independent `max` chains and four `add`
/// chains on 128-bit vectors, so the loop runs at the machine's throughput rather than at the
/// latency of one chain (the plain eight-lane loop took half again as long on the LIBERO grid).
/// LLVM's SLP vectorizer turns exactly this shape into plain `maxps`/`addps`; kept out of line,
/// because once inlined next to other reductions (or with the sums accumulated in memory) it
/// starts shuffling lanes and loses most of the gain.
#[inline(never)]
fn max_and_sum_halves(z: &[f32]) -> (f32, SumProbe) {
    let (a, b) = z.split_at_checked(z.len() / 2).unwrap_or((&[], z));
    let mut ma = [f32::NEG_INFINITY; LANES];
    let mut mb = [f32::NEG_INFINITY; LANES];
    let mut sa = [0.0f32; LANES];
    let mut sb = [0.0f32; LANES];
    for (xa, xb) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        let lanes = ma.iter_mut().zip(mb.iter_mut());
        for (((ma, mb), (sa, sb)), (&xa, &xb)) in lanes
            .zip(sa.iter_mut().zip(sb.iter_mut()))
            .zip(xa.iter().zip(xb))
        {
            *ma = if xa > *ma { xa } else { *ma };
            *mb = if xb > *mb { xb } else { *mb };
            *sa += xa;
            *sb += xb;
        }
    }
    for ((ma, &mb), (sa, &sb)) in ma.iter_mut().zip(&mb).zip(sa.iter_mut().zip(&sb)) {
        *ma = if mb > *ma { mb } else { *ma };
        *sa += sb;
    }
    let m = ma
        .iter()
        .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    (m, sa)
}

/// Adds the probe `b` into `a`, lane by lane.
#[inline]
pub(crate) fn add_probe(a: &mut SumProbe, b: &SumProbe) {
    for (a, &b) in a.iter_mut().zip(b) {
        *a += b;
    }
}

/// Whether every element of `z` is finite, given the [`max_and_sum`] probe of all of them: finite
/// sums prove it; otherwise (an overflow, or a NaN/infinity) a plain scan decides.
#[inline]
pub(crate) fn all_finite(z: &[f32], sums: &SumProbe) -> bool {
    sums.iter().all(|s| s.is_finite()) || z.iter().all(|x| x.is_finite())
}

/// The largest element, or `None` if any element is NaN or infinite; `-inf` when empty.
#[inline]
pub fn lane_max(z: &[f32]) -> Option<f32> {
    let (m, sums) = max_and_sum(z);
    all_finite(z, &sums).then_some(m)
}

/// The largest element, or [`Error::NonFinite`] naming the first NaN or infinity.
/// An empty slice gives `-inf`.
#[inline(always)]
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
#[inline(always)]
pub fn sum(z: &[f32]) -> f32 {
    let mut lanes = Lanes::default();
    lanes.add(z);
    lanes.total()
}

/// A running sum in eight lanes: element `i` of a stream goes to lane `i % 8`, so a stream
/// added in pieces whose lengths are multiples of 8 sums exactly as [`sum`] of the whole.
/// The lanes are public so that a vector kernel can add into them in the same order.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Lanes(pub [f32; LANES]);

impl Lanes {
    /// Adds `z` to the lanes, starting at lane 0.
    #[inline]
    pub fn add(&mut self, z: &[f32]) {
        let chunks = z.chunks_exact(LANES);
        let tail = chunks.remainder();
        for c in chunks {
            for (a, &x) in self.0.iter_mut().zip(c) {
                *a += x;
            }
        }
        for (a, &x) in self.0.iter_mut().zip(tail) {
            *a += x;
        }
    }

    /// The total of the lanes, in lane order.
    #[inline]
    pub fn total(&self) -> f32 {
        self.0.iter().sum()
    }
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

/// `sqrt(x)` in single precision (`libm::sqrtf`), for `no_std` users of the core that need no
/// other `libm` function.
#[inline]
pub fn sqrt(x: f32) -> f32 {
    libm::sqrtf(x)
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
