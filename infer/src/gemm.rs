//! A Linear layer over many rows as one matrix product on faer.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// `y = x W^T + b` for `x: [rows, in]` and `W: [out, in]` row-major (PyTorch's layout), into
/// `y: [rows, out]`; `relu` clamps the result at 0. The bias goes in first and the product
/// accumulates onto it, one pass over `y` fewer.
pub fn linear(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], relu: bool, par: Par) {
    let (n_out, n_in) = (b.len(), w.len().checked_div(b.len()).unwrap_or(0));
    let rows = y.len().checked_div(n_out).unwrap_or(0);
    if n_out == 0 || n_in == 0 || rows == 0 || x.len() != rows * n_in || w.len() != n_out * n_in {
        return;
    }
    for row in y.chunks_exact_mut(n_out) {
        row.copy_from_slice(b);
    }
    let lhs = MatRef::from_row_major_slice(x, rows, n_in);
    let rhs = MatRef::from_row_major_slice(w, n_out, n_in).transpose();
    let dst = MatMut::from_row_major_slice_mut(y, rows, n_out);
    matmul(dst, Accum::Add, lhs, rhs, 1.0f32, par);
    if relu {
        // The core's ReLU (`nn::linear`): negative to 0, everything else (NaN too) kept.
        for v in y.iter_mut() {
            *v = if *v < 0.0 { 0.0 } else { *v };
        }
    }
}
