//! A Linear layer over many rows as one matrix product on faer.
//!
//! faer multiplies a column-major matrix with unit row stride without packing it first. A
//! Linear weight in PyTorch's `[out, in]` row-major layout is not one: every product packs the
//! whole matrix again, which for the few rows of a served request (a chunk's 8 slots) costs
//! several times the product itself (two thirds of `trainer serve`'s time on the LIBERO-shaped
//! head, by `perf`). An [`Engine`](crate::Engine) therefore transposes its weights once
//! ([`transpose_weights`]), and its products read them as [`Layout::Transposed`].

use actionmap_core::spec::{Kind, Param, TensorEntry};
use actionmap_host::kernels::clear_upper_state;
use faer::{Accum, MatMut, MatRef, Par};

/// `dst (+)= alpha lhs rhs` by faer, then the vector registers' upper halves cleared
/// ([`clear_upper_state`]: without it the portable code after a product can run several times
/// slower) on the calling thread, and on every thread of the pool when the product ran there
/// and was large. Every product of the host crates goes through here.
pub fn matmul(
    dst: MatMut<'_, f32>,
    beta: Accum,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    alpha: f32,
    par: Par,
) {
    let macs = dst.nrows() * dst.ncols() * lhs.ncols();
    faer::linalg::matmul::matmul(dst, beta, lhs, rhs, alpha, par);
    clear_upper_state();
    if matches!(par, Par::Rayon(_)) && macs >= BROADCAST_MACS {
        rayon::broadcast(|_| clear_upper_state());
    }
}

/// The smallest product (multiply-adds) after which [`matmul`] clears every pool thread, not
/// only the caller: waking the pool costs about 10 us, which a served chunk's small products
/// do not repay (`trainer serve`'s benchmark head measured 9 % slower with it), while a training
/// step's AdamW ran 4.7x slower without it. 2^26 is about 0.2 ms of product on two cores.
const BROADCAST_MACS: usize = 1 << 26;

/// How the Linear weights a forward pass reads are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// PyTorch's `[out, in]`, row-major: the weights file's order.
    Payload,
    /// `[in, out]`, row-major ([`transpose_weights`]): multiplied without packing.
    Transposed,
}

/// `y = x W^T + b` for `x: [rows, in]` and `W: [out, in]` (stored as `layout` says), into
/// `y: [rows, out]`, all row-major; `relu` clamps the result at 0. The bias goes in first and
/// the product accumulates onto it, one pass over `y` fewer.
pub fn linear(
    w: &[f32],
    b: &[f32],
    x: &[f32],
    y: &mut [f32],
    relu: bool,
    layout: Layout,
    par: Par,
) {
    let (n_out, n_in) = (b.len(), w.len().checked_div(b.len()).unwrap_or(0));
    let rows = y.len().checked_div(n_out).unwrap_or(0);
    if n_out == 0 || n_in == 0 || rows == 0 || x.len() != rows * n_in || w.len() != n_out * n_in {
        return;
    }
    for row in y.chunks_exact_mut(n_out) {
        row.copy_from_slice(b);
    }
    match layout {
        Layout::Payload => {
            let lhs = MatRef::from_row_major_slice(x, rows, n_in);
            let rhs = MatRef::from_row_major_slice(w, n_out, n_in).transpose();
            let dst = MatMut::from_row_major_slice_mut(y, rows, n_out);
            matmul(dst, Accum::Add, lhs, rhs, 1.0f32, par);
        }
        Layout::Transposed => {
            // y^T = W x^T, every operand column-major with unit row stride.
            let lhs = MatRef::from_column_major_slice(w, n_out, n_in);
            let rhs = MatRef::from_column_major_slice(x, n_in, rows);
            let dst = MatMut::from_column_major_slice_mut(y, n_out, rows);
            matmul(dst, Accum::Add, lhs, rhs, 1.0f32, par);
        }
    }
    if relu {
        // The core's ReLU (`nn::linear`): negative to 0, everything else (NaN too) kept.
        for v in y.iter_mut() {
            *v = if *v < 0.0 { 0.0 } else { *v };
        }
    }
}

/// Whether `t` is the weight of a Linear layer (a slot embedding is a rank-2 weight too).
pub fn is_linear_weight(t: &TensorEntry) -> bool {
    t.kind == Kind::Weight && t.rank == 2 && t.param != Param::SlotEmbed
}

/// Rewrites every Linear weight of `params` (laid out by `tensors`) from `[out, in]` to
/// `[in, out]`, row-major: [`Layout::Transposed`]. Tensors outside `params` are left alone.
pub fn transpose_weights(tensors: &[TensorEntry], params: &mut [f32]) {
    let mut tmp = Vec::new();
    for t in tensors.iter().filter(|t| is_linear_weight(t)) {
        let [n_out, n_in] = t.shape;
        let Some(w) = params.get_mut(t.offset..t.offset + t.len()) else {
            continue;
        };
        tmp.clear();
        tmp.extend_from_slice(w);
        // Column-major [out, in] is row-major [in, out]: faer's copy transposes (in blocks).
        MatMut::from_column_major_slice_mut(w, n_out, n_in)
            .copy_from(MatRef::from_row_major_slice(&tmp, n_out, n_in));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The wrapper is faer's product, sequential or on the pool, accumulating or not.
    #[test]
    fn matmul_is_faers_product() {
        let a: Vec<f32> = (0..35).map(|i| (i as f32 * 0.37).sin()).collect(); // 5x7
        let b: Vec<f32> = (0..28).map(|i| (i as f32 * 0.11).cos()).collect(); // 7x4
        for par in [Par::Seq, Par::rayon(2)] {
            for beta in [Accum::Replace, Accum::Add] {
                let (mut got, mut want) = (vec![0.5f32; 20], vec![0.5f32; 20]);
                let lhs = MatRef::from_row_major_slice(&a, 5, 7);
                let rhs = MatRef::from_row_major_slice(&b, 7, 4);
                matmul(
                    MatMut::from_row_major_slice_mut(&mut got, 5, 4),
                    beta,
                    lhs,
                    rhs,
                    1.5,
                    par,
                );
                faer::linalg::matmul::matmul(
                    MatMut::from_row_major_slice_mut(&mut want, 5, 4),
                    beta,
                    lhs,
                    rhs,
                    1.5,
                    Par::Seq,
                );
                assert_eq!(got, want);
            }
        }
    }
}
