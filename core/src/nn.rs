//! Per-row layer math of the head: LayerNorm, affine, Linear, ReLU.
//!
//! The core's forward pass and the trainer's batched one both call these, so there is one
//! definition of each layer (LayerNorm with biased variance and `eps = 1e-5`, as PyTorch).
//!
//! ```
//! use actionmap_core::nn;
//! let mut x = [1.0f32, 2.0, 3.0];
//! let rstd = nn::normalize(&mut x);
//! assert!((x[0] + 1.224_742).abs() < 1e-5 && x[1].abs() < 1e-6);
//! assert!((rstd - 1.224_737).abs() < 1e-5);
//! let mut y = [0.0f32; 2];
//! nn::linear(&[1.0, 0.0, 0.0, -1.0, 0.0, 0.0], &[0.5, 0.0], &[2.0, 1.0, 1.0], &mut y, true);
//! assert_eq!(y, [2.5, 0.0]);
//! ```

use crate::math;
use crate::spec::LAYER_NORM_EPS;

/// Normalizes `x` in place to zero mean and unit (biased) variance; returns `1/sqrt(var + eps)`.
pub fn normalize(x: &mut [f32]) -> f32 {
    let n = x.len().max(1) as f32;
    let mean = math::sum(x) / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let rstd = 1.0 / math::sqrt(var + LAYER_NORM_EPS);
    for v in x.iter_mut() {
        *v = (*v - mean) * rstd;
    }
    rstd
}

/// `x = x * g + b`, elementwise.
pub fn affine(x: &mut [f32], g: &[f32], b: &[f32]) {
    for ((v, &gi), &bi) in x.iter_mut().zip(g).zip(b) {
        *v = *v * gi + bi;
    }
}

/// LayerNorm in place: [`normalize`] then [`affine`].
pub fn layer_norm(x: &mut [f32], g: &[f32], b: &[f32]) {
    normalize(x);
    affine(x, g, b);
}

/// `y = W x + b`, ReLU'd if `relu`; `W` is `[y.len(), x.len()]` row-major.
pub fn linear(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], relu: bool) {
    for ((yo, row), &bo) in y.iter_mut().zip(w.chunks_exact(x.len().max(1))).zip(b) {
        let v = math::dot(row, x) + bo;
        *yo = if relu && v < 0.0 { 0.0 } else { v };
    }
}

/// [`linear`] for every row `x_t` of `x` (`[T, in]`) into the rows of `y` (`[T, out]`), reading
/// `W` once: its rows go in cache-sized blocks past every `x_t`, where `T` separate calls would
/// stream the whole matrix `T` times. Each output is the same dot product as [`linear`]'s.
pub fn linear_rows(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], relu: bool) {
    // 64 rows of a 256-wide layer are 64 KiB: they stay in L2 while the slots pass.
    const BLOCK: usize = 64;
    let n_out = b.len();
    let n_in = w.len().checked_div(n_out).unwrap_or(0);
    if n_in == 0 || n_out == 0 {
        return;
    }
    for (k, (wb, bb)) in w.chunks(BLOCK * n_in).zip(b.chunks(BLOCK)).enumerate() {
        let start = k * BLOCK;
        for (xt, yt) in x.chunks_exact(n_in).zip(y.chunks_exact_mut(n_out)) {
            if let Some(yb) = yt.get_mut(start..start + bb.len()) {
                linear(wb, bb, xt, yb, relu);
            }
        }
    }
}

/// `x = x + ReLU(W t + b)`: the residual block's update from its normalized input `t`.
pub fn residual_relu(w: &[f32], b: &[f32], t: &[f32], x: &mut [f32]) {
    for ((xo, row), &bo) in x.iter_mut().zip(w.chunks_exact(t.len().max(1))).zip(b) {
        let v = math::dot(row, t) + bo;
        *xo += if v > 0.0 { v } else { 0.0 };
    }
}
