//! Row-major matrix products on faer, the one place the trainer multiplies matrices.

use actionmap_infer::gemm::matmul;
use faer::{Accum, MatMut, MatRef};

use crate::threads;

/// A row-major `rows x cols` view of a slice, optionally transposed.
#[derive(Clone, Copy)]
pub struct M<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    /// The stored columns viewed: `first..first + n`.
    first: usize,
    n: usize,
    t: bool,
}

impl<'a> M<'a> {
    /// The `rows x cols` row-major matrix stored in `data`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        debug_assert_eq!(data.len(), rows * cols);
        M {
            data,
            rows,
            cols,
            first: 0,
            n: cols,
            t: false,
        }
    }

    /// Stored columns `range` only (columns of the matrix as stored, before any transpose): a
    /// strided view, no copy.
    pub fn cols(self, range: std::ops::Range<usize>) -> Self {
        debug_assert!(range.start <= range.end && range.end <= self.n);
        M {
            first: self.first + range.start,
            n: range.len(),
            ..self
        }
    }

    /// The transpose (a view, no copy).
    pub fn t(self) -> Self {
        M { t: !self.t, ..self }
    }

    fn view(&self) -> MatRef<'a, f32> {
        let m = MatRef::from_row_major_slice(self.data, self.rows, self.cols)
            .subcols(self.first, self.n);
        if self.t {
            m.transpose()
        } else {
            m
        }
    }
}

/// `c (+)= a b` with `c` a row-major `[a.rows, b.cols]` slice; `add` accumulates.
///
/// A product wider than [`PANEL`] columns runs as panels of at most that many: faer packs the
/// operand it walks along those columns (an output layer's weight) into a buffer per thread
/// that is never freed, as large as the L3 cache allows (32 MiB on a 32 MiB L3), and a narrower
/// product packs less. Every element's sum is formed as before (the same depth blocks, in
/// order), so the result is the same to the bit (tested below).
pub fn gemm(c: &mut [f32], a: M<'_>, b: M<'_>, add: bool) {
    let (av, bv) = (a.view(), b.view());
    let (m, n) = (av.nrows(), bv.ncols());
    let mut dst = MatMut::from_row_major_slice_mut(c, m, n);
    let beta = if add { Accum::Add } else { Accum::Replace };
    let mut j = 0;
    while j < n {
        let w = PANEL.min(n - j);
        let panel = dst.as_mut().subcols_mut(j, w);
        matmul(panel, beta, av, bv.subcols(j, w), 1.0f32, threads::par());
        j += w;
    }
}

/// Widest product [`gemm`] runs in one go, in columns: at most 8 MiB of packed weight (faer's
/// depth block is 512). At the published shape the training step's peak RSS went 980 -> 955 MiB
/// and its time stayed (panels of 1,024 to 8,192 each ran at least as fast as one product, three
/// alternated runs).
const PANEL: usize = 4096;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_naive_products_in_every_orientation() {
        let a: Vec<f32> = (0..6).map(|i| i as f32).collect(); // 2x3
        let b: Vec<f32> = (0..12).map(|i| (i as f32) * 0.5 - 2.0).collect(); // 3x4
        let mut c = vec![0.0; 8];
        gemm(&mut c, M::new(&a, 2, 3), M::new(&b, 3, 4), false);
        for i in 0..2 {
            for j in 0..4 {
                let want: f32 = (0..3).map(|k| a[i * 3 + k] * b[k * 4 + j]).sum();
                assert!((c[i * 4 + j] - want).abs() < 1e-5);
            }
        }
        // (a^T)^T b^T^T, accumulated: doubles the result.
        let (at, bt) = (transpose(&a, 2, 3), transpose(&b, 3, 4));
        let before = c.clone();
        gemm(&mut c, M::new(&at, 3, 2).t(), M::new(&bt, 4, 3).t(), true);
        for (x, y) in c.iter().zip(&before) {
            assert!((x - 2.0 * y).abs() < 1e-4);
        }
    }

    #[test]
    fn column_views_multiply_as_their_copies() {
        let a: Vec<f32> = (0..20).map(|i| (i as f32).sin()).collect(); // 4x5
        let b: Vec<f32> = (0..12).map(|i| (i as f32).cos()).collect(); // 4x3
                                                                       // (a[:, 1..4])^T b: 3x3.
        let mut c = vec![0.0; 9];
        gemm(
            &mut c,
            M::new(&a, 4, 5).cols(1..4).t(),
            M::new(&b, 4, 3),
            false,
        );
        let sub: Vec<f32> = (0..4)
            .flat_map(|r| a[r * 5 + 1..r * 5 + 4].to_vec())
            .collect();
        let mut want = vec![0.0; 9];
        gemm(&mut want, M::new(&sub, 4, 3).t(), M::new(&b, 4, 3), false);
        assert_eq!(c, want);
    }

    /// Panels or not, the same product to the bit: wide enough that faer, in one go, packs
    /// the weight in its tall-matrix path (more rows than its L3 block of 16,384), deep enough
    /// for three depth blocks, accumulating and not.
    #[test]
    fn panels_give_the_one_product_bit_for_bit() {
        let (rows, depth, n) = (32, 1100, 4 * PANEL + 900);
        let x: Vec<f32> = (0..rows * depth)
            .map(|i| (i as f32 * 0.013).sin())
            .collect();
        let w: Vec<f32> = (0..n * depth).map(|i| (i as f32 * 0.007).cos()).collect();
        for add in [false, true] {
            let start: Vec<f32> = (0..rows * n).map(|i| (i % 7) as f32 * 0.25).collect();
            let (mut got, mut want) = (start.clone(), start);
            let (a, b) = (M::new(&x, rows, depth), M::new(&w, n, depth).t());
            gemm(&mut got, a, b, add);
            matmul(
                MatMut::from_row_major_slice_mut(&mut want, rows, n),
                if add { Accum::Add } else { Accum::Replace },
                a.view(),
                b.view(),
                1.0,
                threads::par(),
            );
            assert!(got
                .iter()
                .zip(&want)
                .all(|(g, w)| g.to_bits() == w.to_bits()));
        }
    }

    fn transpose(x: &[f32], r: usize, c: usize) -> Vec<f32> {
        (0..c * r).map(|i| x[(i % r) * c + i / r]).collect()
    }
}
