//! The tile every bf16 product is made of: `MR x NR` outputs summed over bf16 pairs in f32.
//!
//! An operand element is a `u32` holding the bf16 pair of depths `2p` (low half) and `2p + 1`
//! (high half), the layout `vdpbf16ps` multiplies. The tile's left operand is read in place,
//! `A(r, p) = a[r * rs + p * ks]`, so a row-major pair matrix (`rs` its width, `ks = 1`) and a
//! depth-major one (`rs = 1`, `ks` its width) both serve; the right operand is a packed panel,
//! `NR` pairs per depth pair.
//!
//! ```
//! use actionmap_trainer::bf16::kernel::{Kernel, MR, NR};
//! use actionmap_trainer::bf16::pack::pair;
//! let a = vec![pair(1.0, 2.0); MR];
//! let b = vec![pair(3.0, 0.5); NR];
//! let mut tile = [[0.0; NR]; MR];
//! Kernel::Portable.tile(&a, 1, MR, &b, 1, &mut tile);
//! assert_eq!(tile[MR - 1][NR - 1], 1.0 * 3.0 + 2.0 * 0.5);
//! ```

/// Rows of a tile (broadcast from the left operand).
pub const MR: usize = 12;
/// Columns of a tile: two 16-lane vectors.
pub const NR: usize = 32;
/// One tile of f32 outputs.
pub type Tile = [[f32; NR]; MR];

/// Which tile code runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// Scalar f32 arithmetic on the widened bf16 values: any CPU.
    Portable,
    /// `vdpbf16ps` (AVX-512 with `avx512_bf16`): 64 products per instruction.
    Avx512Bf16,
}

impl Kernel {
    /// The fastest tile code this CPU runs.
    pub fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bf16")
            {
                return Kernel::Avx512Bf16;
            }
        }
        Kernel::Portable
    }

    /// Every tile code this CPU runs, portable first.
    pub fn available() -> Vec<Kernel> {
        let mut all = vec![Kernel::Portable];
        if Kernel::detect() == Kernel::Avx512Bf16 {
            all.push(Kernel::Avx512Bf16);
        }
        all
    }

    /// `out[r][c] = sum over p < kps of A(r, p) . b[p * NR + c]`, `A(r, p) = a[r * rs + p * ks]`.
    ///
    /// # Panics
    /// If `a` or `b` is shorter than those indices need.
    pub fn tile(self, a: &[u32], rs: usize, ks: usize, b: &[u32], kps: usize, out: &mut Tile) {
        if kps == 0 {
            *out = [[0.0; NR]; MR];
            return;
        }
        let a_need = (MR - 1) * rs + (kps - 1) * ks + 1;
        assert!(
            a.len() >= a_need && b.len() >= kps * NR,
            "bf16 tile operands too short"
        );
        match self {
            Kernel::Portable => tile_portable(a, rs, ks, b, kps, out),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Avx512Bf16` is only chosen where the CPU has those features (`detect`;
            // the tests run it only then), and the lengths were checked above.
            Kernel::Avx512Bf16 => unsafe { x86::tile(a.as_ptr(), rs, ks, b.as_ptr(), kps, out) },
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx512Bf16 => tile_portable(a, rs, ks, b, kps, out),
        }
    }
}

/// The widened low (even depth) and high (odd depth) halves of a pair.
fn halves(p: u32) -> (f32, f32) {
    (f32::from_bits(p << 16), f32::from_bits(p & 0xffff_0000))
}

/// The reference tile: the odd depth's product added first, then the even one's, as Intel's
/// description of `vdpbf16ps` orders them.
fn tile_portable(a: &[u32], rs: usize, ks: usize, b: &[u32], kps: usize, out: &mut Tile) {
    *out = [[0.0; NR]; MR];
    for (p, bp) in b.chunks_exact(NR).take(kps).enumerate() {
        for (r, row) in out.iter_mut().enumerate() {
            let (alo, ahi) = halves(a[r * rs + p * ks]);
            for (o, &q) in row.iter_mut().zip(bp) {
                let (blo, bhi) = halves(q);
                *o = (*o + ahi * bhi) + alo * blo;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Tile, MR, NR};
    use std::arch::x86_64::*;

    /// 24 accumulators (`MR` rows x two vectors), two vectors of the panel and one broadcast
    /// pair: 27 of the 32 vector registers.
    ///
    /// # Safety
    /// The CPU has `avx512f` and `avx512bf16`; `a` is readable at `r * rs + p * ks` and `b` at
    /// `p * NR + c` for `r < MR`, `p < kps`, `c < NR`.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn tile(
        a: *const u32,
        rs: usize,
        ks: usize,
        b: *const u32,
        kps: usize,
        out: &mut Tile,
    ) {
        let mut lo = [_mm512_setzero_ps(); MR];
        let mut hi = [_mm512_setzero_ps(); MR];
        for p in 0..kps {
            // SAFETY: within the bounds the caller guarantees.
            let (b0, b1, ap) = unsafe {
                let bp = b.add(p * NR);
                (
                    _mm512_loadu_si512(bp.cast()),
                    _mm512_loadu_si512(bp.add(16).cast()),
                    a.add(p * ks),
                )
            };
            let (b0, b1): (__m512bh, __m512bh) = (to_bh(b0), to_bh(b1));
            for r in 0..MR {
                // SAFETY: as above.
                let x = to_bh(_mm512_set1_epi32(
                    unsafe { ap.add(r * rs).read_unaligned() } as i32,
                ));
                lo[r] = _mm512_dpbf16_ps(lo[r], x, b0);
                hi[r] = _mm512_dpbf16_ps(hi[r], x, b1);
            }
        }
        for ((row, l), h) in out.iter_mut().zip(lo).zip(hi) {
            let (left, right) = row.split_at_mut(16);
            // SAFETY: each half is 16 floats.
            unsafe {
                _mm512_storeu_ps(left.as_mut_ptr(), l);
                _mm512_storeu_ps(right.as_mut_ptr(), h);
            }
        }
    }

    #[inline(always)]
    fn to_bh(v: __m512i) -> __m512bh {
        // SAFETY: both are 512 bits of plain data.
        unsafe { std::mem::transmute(v) }
    }
}
