//! Batched layers with hand-written backward passes: LayerNorm, ReLU, bias, Linear.
//!
//! Rows are independent samples (chunk slots), processed in parallel with rayon. The per-row
//! normalization is `actionmap_core::nn`'s, so the trainer's forward pass is the core's. A
//! Linear's products run in the [`Precision`] asked for: faer's f32, or [`bf16`]'s.

use std::ops::Range;

use actionmap_core::nn;
use rayon::prelude::*;

use crate::bf16::{self, kernel::Kernel, Precision};
use crate::gemm::{gemm, M};

/// What a LayerNorm keeps for its backward pass.
#[derive(Default, Clone)]
pub struct NormCache {
    /// Normalized input before the affine map, `[rows, n]`.
    pub xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)` per row.
    pub rstd: Vec<f32>,
}

/// `y = LayerNorm(x) * g + b` row by row; fills `cache`.
pub fn layer_norm(
    x: &[f32],
    n: usize,
    g: &[f32],
    b: &[f32],
    y: &mut Vec<f32>,
    cache: &mut NormCache,
) {
    let rows = x.len() / n;
    cache.xhat.clear();
    cache.xhat.extend_from_slice(x);
    cache.rstd.resize(rows, 0.0);
    cache
        .xhat
        .par_chunks_mut(n)
        .zip(cache.rstd.par_iter_mut())
        .for_each(|(row, r)| *r = nn::normalize(row));
    y.clear();
    y.extend_from_slice(&cache.xhat);
    y.par_chunks_mut(n).for_each(|row| nn::affine(row, g, b));
}

/// Backward of [`layer_norm`]: writes `dg`, `db`, and writes (or with `true`, adds) `dx` when
/// asked.
pub fn layer_norm_backward(
    dy: &[f32],
    n: usize,
    g: &[f32],
    cache: &NormCache,
    dg: &mut [f32],
    db: &mut [f32],
    dx: Option<(&mut [f32], bool)>,
) {
    // Parameter gradients: column sums over rows, in a fixed order for determinism.
    dg.fill(0.0);
    db.fill(0.0);
    for (dyr, xr) in dy.chunks_exact(n).zip(cache.xhat.chunks_exact(n)) {
        for (((dgj, dbj), &d), &xh) in dg.iter_mut().zip(db.iter_mut()).zip(dyr).zip(xr) {
            *dgj += d * xh;
            *dbj += d;
        }
    }
    let Some((dx, add)) = dx else { return };
    dx.par_chunks_mut(n)
        .zip(dy.par_chunks(n))
        .zip(cache.xhat.par_chunks(n))
        .zip(cache.rstd.par_iter())
        .for_each(|(((dxr, dyr), xr), &rstd)| {
            let inv_n = 1.0 / n as f32;
            let (mut m1, mut m2) = (0.0f32, 0.0f32);
            for ((&d, &gj), &xh) in dyr.iter().zip(g).zip(xr) {
                let dxh = d * gj;
                m1 += dxh;
                m2 += dxh * xh;
            }
            let (m1, m2) = (m1 * inv_n, m2 * inv_n);
            for (((o, &d), &gj), &xh) in dxr.iter_mut().zip(dyr).zip(g).zip(xr) {
                let v = rstd * (d * gj - m1 - xh * m2);
                *o = if add { *o + v } else { v };
            }
        });
}

/// `y = x W^T + b` for `x: [rows, i]`, `W: [o, i]`, `y: [rows, o]`.
pub fn linear(x: &[f32], i: usize, w: &[f32], b: &[f32], y: &mut Vec<f32>, p: Precision) {
    let rows = x.len() / i;
    let o = b.len();
    y.resize(rows * o, 0.0);
    match p {
        Precision::F32 => {
            // The bias first, then the product accumulated onto it: one pass over `y` fewer
            // than adding the bias afterwards (the logits are the step's largest tensor).
            y.par_chunks_mut(o).for_each(|row| row.copy_from_slice(b));
            gemm(y, M::new(x, rows, i), M::new(w, o, i).t(), true);
        }
        Precision::Bf16 => bf16::linear(Kernel::detect(), x, rows, i, w, o, Some(b), y),
    }
}

/// Backward of [`linear`] into its input: `dx (+)= dy W` for `W: [o, i]`.
pub fn linear_input_grad(dy: &[f32], w: &[f32], i: usize, dx: &mut [f32], add: bool, p: Precision) {
    let o = w.len() / i;
    let rows = dy.len() / o;
    match p {
        Precision::F32 => gemm(dx, M::new(dy, rows, o), M::new(w, o, i), add),
        Precision::Bf16 => bf16::input_grad(Kernel::detect(), dy, rows, w, o, i, dx, add),
    }
}

/// Backward of [`linear`] into its bias: `db = colsum(dy[:, cols])` for `dy: [rows, o]`.
pub fn bias_grad(dy: &[f32], o: usize, cols: Range<usize>, db: &mut [f32]) {
    let rows = dy.len() / o.max(1);
    let ones = vec![1.0f32; rows];
    gemm(
        db,
        M::new(&ones, 1, rows),
        M::new(dy, rows, o).cols(cols),
        false,
    );
}

/// Backward of [`linear`] into its weight, a tile of output rows at a time.
pub enum WeightGrad<'a> {
    /// faer's f32 products with the input as it is.
    F32 {
        /// The Linear's input, `[rows, i]`.
        x: &'a [f32],
        /// Its width.
        i: usize,
    },
    /// bf16 products with the input packed once.
    Bf16(bf16::WeightGrad),
}

impl<'a> WeightGrad<'a> {
    /// For the Linear whose input was `x: [rows, i]`.
    pub fn new(x: &'a [f32], i: usize, p: Precision) -> Self {
        match p {
            Precision::F32 => WeightGrad::F32 { x, i },
            Precision::Bf16 => WeightGrad::Bf16(bf16::WeightGrad::new(
                Kernel::detect(),
                x,
                x.len() / i.max(1),
                i,
            )),
        }
    }

    /// Whether [`WeightGrad::tile`] forms the bias's gradient as cheaply as it packs `dy`
    /// (bf16), so that the caller should ask it to rather than form it whole (f32: faer).
    pub fn sums_bias(&self) -> bool {
        matches!(self, WeightGrad::Bf16(_))
    }

    /// Rows `out` of the weight's gradient: `dW[out] = dy[:, out]^T x`, with `dy: [rows, o]`
    /// and `dw: [out.len(), i]`; with `db`, the bias's gradient at `out` too ([`bias_grad`];
    /// bf16 sums it as it packs `dy`).
    pub fn tile(
        &self,
        dy: &[f32],
        o: usize,
        out: Range<usize>,
        dw: &mut [f32],
        db: Option<&mut [f32]>,
    ) {
        match self {
            WeightGrad::F32 { x, i } => {
                let rows = dy.len() / o;
                if let Some(db) = db {
                    bias_grad(dy, o, out.clone(), db);
                }
                gemm(
                    dw,
                    M::new(dy, rows, o).cols(out).t(),
                    M::new(x, rows, *i),
                    false,
                );
            }
            WeightGrad::Bf16(g) => g.tile(dy, o, out, dw, db),
        }
    }
}

/// ReLU in place.
pub fn relu(x: &mut [f32]) {
    x.par_iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Zeroes `dy` where the ReLU output `y` was not positive.
pub fn relu_backward(dy: &mut [f32], y: &[f32]) {
    dy.par_iter_mut().zip(y.par_iter()).for_each(|(d, &v)| {
        if v <= 0.0 {
            *d = 0.0;
        }
    });
}
