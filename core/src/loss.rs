//! The soft cross-entropy of eq. (2), its gradient, and the gripper's BCE.
//!
//! For one chunk slot and one branch, `CE(z, q) = logsumexp(z) - sum_b q(b) z(b)` and
//! `dCE/dz = softmax(z) - q`. Both are formed from the separable [`Blob`] without a dense target;
//! the trainer calls exactly these functions. The exponentials are [`math::exp_fast`] (within an
//! ulp of `libm::expf`): in the trainer's step, `libm::expf` took 40% of the CPU default's time.
//!
//! ```
//! use actionmap_core::{Axis, Grid3, Blob, loss};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 4)?, [4, 4, 4])?;
//! let q = Blob::new(&grid, [0.1, 0.2, -0.3], 0.2)?;
//! let mut z = [0.0f32; 64];
//! q.fill(&mut z)?;
//! z.iter_mut().for_each(|v| *v = v.ln());
//! // At z = log q the loss equals the target's entropy, its minimum.
//! assert!((loss::soft_cross_entropy(&z, &q)? - q.entropy()).abs() < 1e-5);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Result, What};
use crate::math;
use crate::target::Blob;

/// Soft cross-entropy of logits `z` against the target `q`.
pub fn soft_cross_entropy(z: &[f32], q: &Blob) -> Result<f32> {
    let m = math::max_finite(z, What::Logits)?;
    // Both terms shifted by the maximum, so huge finite logits lose no precision: the
    // log-sum-exp is formed as ln sum e^(z - m), never as (m + ln sum) - m, which rounds the
    // sum away once m is large (all logits 3e38 gave 0, not ln n).
    let qz = q.dot_shifted(z, m)?;
    Ok(libm::logf(exp_sum_shifted(z, m)) - qz)
}

/// Replaces `z` by `e^(z - m)` and returns the sum, in the lane order of [`exp_sum_shifted`]
/// (so the gradient's normalizer is exactly the loss's).
#[inline(always)]
fn exp_in_place_sum(z: &mut [f32], m: f32) -> f32 {
    // A plain map loop, so the exponential vectorizes; the sum is a second pass over data
    // still in cache.
    for x in z.iter_mut() {
        *x = math::exp_fast(*x - m);
    }
    math::sum(z)
}

/// `sum e^(z - m)`, equal to [`exp_in_place_sum`]'s total, without writing `z`.
fn exp_sum_shifted(z: &[f32], m: f32) -> f32 {
    // Blocks a multiple of the lane count long keep every element in the lane `math::sum`
    // gives it, so both totals round identically.
    const BLOCK: usize = 256;
    let mut buf = [0.0f32; BLOCK];
    let mut lanes = math::Lanes::default();
    for c in z.chunks(BLOCK) {
        for (e, &x) in buf.iter_mut().zip(c) {
            *e = math::exp_fast(x - m);
        }
        lanes.add(buf.get(..c.len()).unwrap_or_default());
    }
    lanes.total()
}

/// Soft cross-entropy of `z` against `q`; overwrites `z` with `scale * (softmax(z) - q)`, the
/// gradient of `scale * CE` (use `scale = 1 / (batch * slots)` for the published mean).
/// Always inlined, with its passes, so that a caller compiled for wider vectors (the host's
/// dispatched copy) vectorizes them for those.
#[inline(always)]
pub fn soft_cross_entropy_grad(z: &mut [f32], q: &Blob, scale: f32) -> Result<f32> {
    let m = math::max_finite(z, What::Logits)?;
    let qz = q.dot_shifted(z, m)?;
    // One exponential per logit: z becomes e^(z - m), then scale * (e / sum - q).
    let total = exp_in_place_sum(z, m);
    q.sub_from_scaled(z, 1.0 / total, scale)?;
    Ok(libm::logf(total) - qz)
}

/// Cross-entropy of two-or-more-bin logits against a one-hot label; overwrites `z` with
/// `scale * (softmax(z) - onehot)`.
pub fn one_hot_cross_entropy_grad(z: &mut [f32], label: usize, scale: f32) -> Result<f32> {
    let m = math::max_finite(z, What::Gripper)?;
    // Shifted by the maximum, as in soft_cross_entropy, so huge logits keep ln sum e^(z - m).
    let total = exp_sum_shifted(z, m);
    let zl = z.get(label).map_or(-m, |&v| v - m);
    let inv = 1.0 / total;
    for (i, v) in z.iter_mut().enumerate() {
        let hot = if i == label { 1.0 } else { 0.0 };
        *v = scale * (math::exp_fast(*v - m) * inv - hot);
    }
    Ok(libm::logf(total) - zl)
}

/// Binary cross-entropy with logits for label `y` (the gripper: `y = gt > 0`), stable form
/// `max(z, 0) - z y + ln(1 + e^-|z|)`.
pub fn bce_with_logits(z: f32, y: bool) -> f32 {
    let yf = if y { 1.0 } else { 0.0 };
    z.max(0.0) - z * yf + libm::log1pf(libm::expf(-libm::fabsf(z)))
}

/// Gradient of [`bce_with_logits`] with respect to `z`: `sigmoid(z) - y`.
pub fn bce_with_logits_grad(z: f32, y: bool) -> f32 {
    math::sigmoid(z) - if y { 1.0 } else { 0.0 }
}

/// Gradient of `|p - t|` with respect to `p`: the sign of `p - t` (0 at equality).
pub fn l1_grad(p: f32, t: f32) -> f32 {
    if p > t {
        1.0
    } else if p < t {
        -1.0
    } else {
        0.0
    }
}

/// Mean absolute error, the L1 regression baseline's loss, for one normalized action.
pub fn l1(pred: &[f32], target: &[f32]) -> f32 {
    let n = pred.len().min(target.len()).max(1);
    pred.iter()
        .zip(target)
        .map(|(p, t)| libm::fabsf(p - t))
        .sum::<f32>()
        / n as f32
}
