//! The products of `trainer fit --precision bf16`: operands rounded to bf16, sums in f32.
//!
//! What `torch.autocast(bfloat16)` does to a Linear on a CPU, but with f32 outputs: every
//! Linear's three products (forward, input gradient, weight gradient) round both operands to
//! bf16 as they are packed and sum the exact products in f32, 64 per `vdpbf16ps` where the CPU
//! has `avx512_bf16`, twice the f32 FMA's rate. Parameters, AdamW's moments, the loss and
//! every other pass stay f32. Each output element's sum runs in a fixed order (depth blocks
//! in order, then the tile), so the result does not depend on the thread count.
//!
//! | product | left operand, pairs read in place | right operand, packed in panels of `NR` columns |
//! |---|---|---|
//! | [`linear`]: `y = b + x W^T` | `x`'s rows | `W^T`, [`G`] columns per task, transposed in registers |
//! | [`input_grad`]: `dx (+)= dy W` | `dy`'s rows, [`KC`] columns at a time | `W`'s rows, interleaved |
//! | [`WeightGrad`]: `dW = dy^T x` | `dy`'s columns, interleaved by rows (and summed: the bias's gradient) | `x`'s rows, interleaved |
//!
//! The forward product runs one task per [`G`] output columns, each packing its own panels and
//! writing only its columns; the gradients give each thread a contiguous share of their tile
//! rows, over which each panel stays in L1.
//!
//! ```
//! use actionmap_trainer::bf16::{self, kernel::Kernel};
//! // y = b + x W^T for x = [1, 2], W = [[3, 4]] and b = [0.5]: 11.5.
//! let mut y = vec![0.0];
//! bf16::linear(Kernel::detect(), &[1.0, 2.0], 1, 2, &[3.0, 4.0], 1, Some(&[0.5]), &mut y);
//! assert_eq!(y, [11.5]);
//! ```

pub mod kernel;
pub mod pack;

use std::cell::RefCell;
use std::fmt;
use std::ops::{Deref, DerefMut, Range};
use std::str::FromStr;

use kernel::{Kernel, Tile, MR, NR};
use rayon::prelude::*;

/// The arithmetic of the trainer's matrix products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 operands (faer).
    #[default]
    F32,
    /// bf16 operands, f32 sums (this module).
    Bf16,
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        })
    }
}

impl FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            _ => Err(format!("unknown precision {s:?} (f32 or bf16)")),
        }
    }
}

/// Depth block of the gradient products: [`input_grad`]'s `W` rows are 1 MiB of pairs at
/// 1,024 columns.
pub const KC: usize = 512;

/// Depth block of [`linear`]: the published trunk's whole width, so that `y` is written once
/// (not written, then read and written again). Its panels, 64 KiB, stream from L2 instead of
/// staying in L1; the translation head's forward product measured 67-70 ms against 72-73 at
/// [`KC`] (7 steps in each of 3 alternated runs).
pub const KC_FORWARD: usize = 1024;

thread_local! {
    /// Buffers of earlier products, for the next ones: a product would otherwise allocate and
    /// free a megabyte per depth block (135 of them in the translation head's input gradient),
    /// each a fresh mapping to fault in; reusing them took the published step from 0.37-0.40
    /// to 0.36-0.37 s.
    static SPARE: RefCell<Vec<Vec<u32>>> = const { RefCell::new(Vec::new()) };
}

/// `len` pairs of scratch from the calling thread's spares, back to them when dropped. Its
/// contents are left over from earlier use: every user writes what it reads.
struct Buf(Vec<u32>);

impl Buf {
    fn take(len: usize) -> Buf {
        let mut v = SPARE.with(|s| s.borrow_mut().pop()).unwrap_or_default();
        if v.len() >= len {
            v.truncate(len);
        } else {
            v.resize(len, 0);
        }
        Buf(v)
    }
}

impl Drop for Buf {
    fn drop(&mut self) {
        let v = std::mem::take(&mut self.0);
        SPARE.with(|s| s.borrow_mut().push(v));
    }
}

impl Deref for Buf {
    type Target = [u32];
    fn deref(&self) -> &[u32] {
        &self.0
    }
}

impl DerefMut for Buf {
    fn deref_mut(&mut self) -> &mut [u32] {
        &mut self.0
    }
}

/// A right operand in panels of `NR` columns: panel `j` is `[kps][NR]` pairs, zero past the
/// matrix.
struct Panels {
    data: Buf,
    kps: usize,
    n: usize,
}

impl Panels {
    fn count(&self) -> usize {
        self.n.div_ceil(NR)
    }

    fn panel(&self, j: usize) -> &[u32] {
        &self.data[j * self.kps * NR..][..self.kps * NR]
    }

    /// Room for `n` columns of `kps` pairs, its contents left to the caller to write.
    fn with_shape(kps: usize, n: usize) -> Panels {
        Panels {
            data: Buf::take(n.div_ceil(NR) * kps * NR),
            kps,
            n,
        }
    }

    /// `B(p, c) = pair(s[2p][c], s[2p + 1][c])` for `s` row-major `[depth, n]`, a panel per
    /// task.
    fn from_rows(k: Kernel, s: &[f32], depth: usize, n: usize) -> Panels {
        let mut b = Panels::with_shape(depth.div_ceil(2), n);
        if b.kps > 0 {
            b.data
                .par_chunks_mut(b.kps * NR)
                .enumerate()
                .for_each(|(j, panel)| {
                    let c = j * NR..(j * NR + NR).min(n);
                    for (p, d) in panel.chunks_exact_mut(NR).enumerate() {
                        let even = &s[2 * p * n..][c.clone()];
                        let odd = (2 * p + 1 < depth).then(|| &s[(2 * p + 1) * n..][c.clone()]);
                        k.interleave(even, odd, d);
                        d[c.len()..].fill(0);
                    }
                });
        }
        b
    }

    /// `B(p, c) = pair(s[c][2p], s[c][2p + 1])` for `s` row-major `[n, stride]`, its first
    /// `depth` columns: `s^T`, on the calling thread (one task of [`linear`]).
    fn from_cols(k: Kernel, s: &[f32], n: usize, stride: usize, depth: usize) -> Panels {
        let mut b = Panels::with_shape(depth.div_ceil(2), n);
        if b.kps > 0 {
            for (j, panel) in b.data.chunks_mut(b.kps * NR).enumerate() {
                k.pairs_t(s, stride, depth, j * NR..(j * NR + NR).min(n), panel);
            }
        }
        b
    }
}

/// `x`'s rows as pairs, `rs = kps` apart, zero rows up to a whole tile.
fn row_pairs(k: Kernel, x: &[f32], rows: usize, width: usize, stride: usize) -> Buf {
    let kps = width.div_ceil(2);
    let mut a = Buf::take(rows.div_ceil(MR) * MR * kps);
    a.par_chunks_mut(kps).enumerate().for_each(|(r, d)| {
        if r < rows {
            k.pairs(&x[r * stride..][..width], d);
        } else {
            d.fill(0);
        }
    });
    a
}

/// `c[:, col0..] += A B` over the pairs `p0..p0 + b.kps` of `A` ([`row_pairs`], `kps` per
/// row) for every tile row, or with `start` (`c`'s width), `c[:, col0..] = start + A B`; `c`
/// is one task's columns.
#[allow(clippy::too_many_arguments)]
fn tiles(
    k: Kernel,
    a: &[u32],
    kps: usize,
    p0: usize,
    b: &Panels,
    rows: usize,
    c: &Columns<'_>,
    col0: usize,
    start: Option<&[f32]>,
) {
    let mut t: Tile = [[0.0; NR]; MR];
    for m in 0..rows.div_ceil(MR) {
        for j in 0..b.count() {
            k.tile(&a[m * MR * kps + p0..], kps, 1, b.panel(j), b.kps, &mut t);
            let out = col0 + j * NR..col0 + (j * NR + NR).min(b.n);
            for (r, row) in (m * MR..rows).zip(&t) {
                // SAFETY: the caller's task alone writes these columns.
                let cr = unsafe { c.row(r, out.clone()) };
                match start {
                    Some(s) => {
                        for ((v, &d), &s) in cr.iter_mut().zip(row).zip(&s[out.clone()]) {
                            *v = s + d;
                        }
                    }
                    None => {
                        for (v, &d) in cr.iter_mut().zip(row) {
                            *v += d;
                        }
                    }
                }
            }
        }
    }
}

/// Output columns of one task: four panels, 256 KiB of pairs per depth block.
pub const G: usize = 4 * NR;

/// `y = b + x W^T` for `x: [rows, i]`, `W: [o, i]`, `b: [o]`, `y: [rows, o]`; without `b`,
/// `y += x W^T`.
///
/// One task per [`G`] output columns packs its own panels of `W^T` and writes only its columns
/// of `y`: the product's only fork, and no packing shared between threads. The bias goes in
/// with the first depth block's sums, `(b + s1) + s2` as if `y` had held it (no pass over `y`
/// to write it first, none to read it back).
#[allow(clippy::too_many_arguments)]
pub fn linear(
    k: Kernel,
    x: &[f32],
    rows: usize,
    i: usize,
    w: &[f32],
    o: usize,
    b: Option<&[f32]>,
    y: &mut [f32],
) {
    if rows == 0 || o == 0 {
        return;
    }
    if i == 0 {
        if let Some(b) = b {
            y.chunks_exact_mut(o).for_each(|r| r.copy_from_slice(b));
        }
        return;
    }
    let kps = i.div_ceil(2);
    let a = row_pairs(k, x, rows, i, i);
    let y = Columns::new(y, o);
    (0..o.div_ceil(G)).into_par_iter().for_each(|g| {
        let cols = g * G..(g * G + G).min(o);
        for p0 in (0..kps).step_by(KC_FORWARD / 2) {
            let depth = KC_FORWARD.min(i - 2 * p0);
            let panels = Panels::from_cols(k, &w[cols.start * i + 2 * p0..], cols.len(), i, depth);
            let start = if p0 == 0 { b } else { None };
            tiles(k, &a, kps, p0, &panels, rows, &y, cols.start, start);
        }
    });
}

/// `dx (+)= dy W` for `dy: [rows, o]`, `W: [o, i]`, `dx: [rows, i]`; `add` accumulates.
///
/// Over depth blocks of [`KC`]: `dy`'s block and `W`'s rows packed by all threads, then each
/// thread adds the block's product to its [`share`] of `dx`'s rows ([`by_shares`]); without
/// `add`, the first block writes them. (One task per column group packing its own panels, as
/// [`linear`] runs, was 10 % slower here.)
#[allow(clippy::too_many_arguments)]
pub fn input_grad(
    k: Kernel,
    dy: &[f32],
    rows: usize,
    w: &[f32],
    o: usize,
    i: usize,
    dx: &mut [f32],
    add: bool,
) {
    if o == 0 && !add {
        dx.fill(0.0);
    }
    if rows == 0 || i == 0 {
        return;
    }
    for k0 in (0..o).step_by(KC) {
        let kn = KC.min(o - k0);
        let (a, kps) = (row_pairs(k, &dy[k0..], rows, kn, o), kn.div_ceil(2));
        let b = Panels::from_rows(k, &w[k0 * i..(k0 + kn) * i], kn, i);
        by_shares(k, dx, &b, |m| (&a[m * MR * kps..], kps, 1), add || k0 > 0);
    }
}

/// `c (+)= A B` for `c` row-major `[rows, b.n]`, tile row `m`'s left operand `left(m)` (its
/// pairs, `rs`, `ks`): each thread takes a [`share`] of the tile rows and walks the panels
/// once, each staying in L1 over the share's tiles.
fn by_shares<'a>(
    k: Kernel,
    c: &mut [f32],
    b: &Panels,
    left: impl Fn(usize) -> (&'a [u32], usize, usize) + Sync,
    add: bool,
) {
    let n = b.n;
    if n == 0 {
        return;
    }
    let per = share(c.len() / n);
    c.par_chunks_mut(per * MR * n)
        .enumerate()
        .for_each(|(s, cs)| {
            let mut t: Tile = [[0.0; NR]; MR];
            for j in 0..b.count() {
                let cols = j * NR..(j * NR + NR).min(n);
                for (m, cs) in cs.chunks_mut(MR * n).enumerate() {
                    let (a, rs, ks) = left(s * per + m);
                    k.tile(a, rs, ks, b.panel(j), b.kps, &mut t);
                    for (cr, row) in cs.chunks_exact_mut(n).zip(&t) {
                        let (cr, row) = (&mut cr[cols.clone()], &row[..cols.len()]);
                        if add {
                            cr.iter_mut().zip(row).for_each(|(v, &d)| *v += d);
                        } else {
                            cr.copy_from_slice(row);
                        }
                    }
                }
            }
        });
}

/// A row-major matrix whose pieces tasks write, each its own.
struct Columns<'a, T = f32> {
    ptr: *mut T,
    rows: usize,
    ld: usize,
    _y: std::marker::PhantomData<&'a mut [T]>,
}

// SAFETY: `Columns` hands out disjoint pieces only (the callers' contract), of plain data.
unsafe impl<T: Send> Sync for Columns<'_, T> {}

impl<'a, T> Columns<'a, T> {
    fn new(y: &'a mut [T], ld: usize) -> Self {
        Columns {
            ptr: y.as_mut_ptr(),
            rows: y.len() / ld,
            ld,
            _y: std::marker::PhantomData,
        }
    }

    /// Columns `cols` of row `r`.
    ///
    /// # Safety
    /// No other live slice from this `Columns` overlaps them.
    #[allow(clippy::mut_from_ref)]
    unsafe fn row(&self, r: usize, cols: Range<usize>) -> &mut [T] {
        assert!(r < self.rows && cols.start <= cols.end && cols.end <= self.ld);
        // SAFETY: in bounds (checked), exclusive by the caller's contract, and the borrow of
        // `y` in `new` outlives `self`.
        unsafe {
            std::slice::from_raw_parts_mut(self.ptr.add(r * self.ld + cols.start), cols.len())
        }
    }
}

/// Tiles of `MR` rows each thread takes of `rows`: one contiguous share per thread, so that
/// it walks the right operand's panels once, each panel staying in L1 over its share's tiles.
fn share(rows: usize) -> usize {
    rows.div_ceil(MR)
        .div_ceil(rayon::current_num_threads())
        .max(1)
}

/// Columns of `dy` one task of [`WeightGrad::tile`] packs (and sums, for the bias).
const DB: usize = 64;

/// The weight gradients of one Linear, `dW = dy^T x`, in tiles of output rows: `x` packed once.
pub struct WeightGrad {
    k: Kernel,
    x: Panels,
    rows: usize,
}

impl WeightGrad {
    /// For the Linear whose input was `x: [rows, i]`.
    pub fn new(k: Kernel, x: &[f32], rows: usize, i: usize) -> WeightGrad {
        WeightGrad {
            k,
            x: Panels::from_rows(k, x, rows, i),
            rows,
        }
    }

    /// `dw = dy[:, out]^T x` for `dy: [rows, o]`, `dw: [out.len(), i]`; with `db`, also the
    /// bias's gradient `db = colsum(dy[:, out])`, summed over the rows in order as `dy` is
    /// packed (no pass of its own over `dy`).
    pub fn tile(
        &self,
        dy: &[f32],
        o: usize,
        out: Range<usize>,
        dw: &mut [f32],
        db: Option<&mut [f32]>,
    ) {
        let (k, rows) = (self.k, self.rows);
        let (m, kps) = (out.len(), self.x.kps);
        if m == 0 {
            return;
        }
        let width = m.div_ceil(MR) * MR;
        let mut a = Buf::take(kps * width);
        {
            let pairs = Columns::new(&mut a, width);
            let sums = db.map(|db| Columns::new(db, m));
            (0..m.div_ceil(DB)).into_par_iter().for_each(|g| {
                let c = g * DB..(g * DB + DB).min(m);
                let cols = out.start + c.start..out.start + c.end;
                // SAFETY: columns `c` of the sums and of every pair row are this task's alone.
                let mut sum = sums.as_ref().map(|s| unsafe { s.row(0, c.clone()) });
                if let Some(s) = sum.as_mut() {
                    s.fill(0.0);
                }
                for p in 0..kps {
                    let even = &dy[2 * p * o..][cols.clone()];
                    let odd = (2 * p + 1 < rows).then(|| &dy[(2 * p + 1) * o..][cols.clone()]);
                    // SAFETY: as above.
                    k.interleave(even, odd, unsafe { pairs.row(p, c.clone()) });
                    if let Some(s) = sum.as_mut() {
                        for r in std::iter::once(even).chain(odd) {
                            s.iter_mut().zip(r).for_each(|(s, &v)| *s += v);
                        }
                    }
                }
            });
        }
        a.chunks_exact_mut(width).for_each(|r| r[m..].fill(0));
        if kps == 0 {
            dw.fill(0.0);
            return;
        }
        by_shares(k, dw, &self.x, |r| (&a[r * MR..], 1, width), false);
    }
}
