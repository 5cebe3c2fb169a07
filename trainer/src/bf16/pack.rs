//! f32 -> bf16 pairs: the rounding, and the two shapes the products read.
//!
//! Rounding is to nearest, ties to even, as `vcvtne2ps2bf16` rounds: NaN stays NaN (quiet), a
//! subnormal becomes a zero of its sign (the instruction treats them as zero). The AVX-512
//! packers give the portable ones' bits (tested below).
//!
//! ```
//! use actionmap_trainer::bf16::pack::{bf16, pair};
//! assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80); // a tie: to the even neighbour, 1.0
//! assert_eq!(pair(1.0, -2.0), 0xc000_3f80);
//! ```

use std::ops::Range;

use super::kernel::{Kernel, NR};

/// `x` rounded to bf16 (its bits).
pub fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    if b & 0x7f80_0000 == 0 {
        return ((b >> 16) & 0x8000) as u16;
    }
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// The pair of depths `2p` (`lo`) and `2p + 1` (`hi`).
pub fn pair(lo: f32, hi: f32) -> u32 {
    u32::from(bf16(lo)) | u32::from(bf16(hi)) << 16
}

/// Pair `p` of one row's consecutive values, a missing last value zero.
fn pair_at(row: &[f32], p: usize) -> u32 {
    pair(row[2 * p], row.get(2 * p + 1).copied().unwrap_or(0.0))
}

impl Kernel {
    /// One row's consecutive values as pairs: `dst[p] = pair(src[2p], src[2p + 1])`, a missing
    /// last value zero; `dst` holds at least `src.len().div_ceil(2)` pairs, the rest untouched.
    pub fn pairs(self, src: &[f32], dst: &mut [u32]) {
        let n = src.len().div_ceil(2);
        let dst = &mut dst[..n];
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if self == Kernel::Avx512Bf16 {
            // SAFETY: `Avx512Bf16` is only chosen where the CPU has it; the slices bound the
            // accesses.
            done = unsafe { x86::pairs(src, dst) };
        }
        for (p, d) in dst.iter_mut().enumerate().skip(done) {
            *d = pair_at(src, p);
        }
    }

    /// Two rows side by side: `dst[c] = pair(even[c], odd[c])` (`odd` missing: zeros), over
    /// `even.len()` columns.
    pub fn interleave(self, even: &[f32], odd: Option<&[f32]>, dst: &mut [u32]) {
        let n = even.len();
        let dst = &mut dst[..n];
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if self == Kernel::Avx512Bf16 {
            if let Some(odd) = odd {
                // SAFETY: as in `pairs`.
                done = unsafe { x86::interleave(even, &odd[..n], dst) };
            }
        }
        for (c, d) in dst.iter_mut().enumerate().skip(done) {
            *d = pair(even[c], odd.map_or(0.0, |o| o[c]));
        }
    }

    /// The first `depth` values of rows `cols` of `s` (row-major, rows `stride` apart)
    /// transposed into a panel of pairs: `panel[p * NR + c] = pair(s[cols[c]][2p],
    /// s[cols[c]][2p + 1])`, zero past `cols`.
    pub fn pairs_t(
        self,
        s: &[f32],
        stride: usize,
        depth: usize,
        cols: Range<usize>,
        panel: &mut [u32],
    ) {
        let (n, kps) = (cols.len(), depth.div_ceil(2));
        let panel = &mut panel[..kps * NR];
        let row = |c: usize| &s[(cols.start + c) * stride..][..depth];
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if self == Kernel::Avx512Bf16 && n == NR {
            let rows: [&[f32]; NR] = std::array::from_fn(row);
            // SAFETY: as in `pairs`.
            done = unsafe { x86::pairs_t(&rows, depth, panel) };
        }
        if n < NR {
            panel.fill(0);
        }
        for c in 0..n {
            let row = row(c);
            for (p, d) in panel.chunks_exact_mut(NR).enumerate().skip(done) {
                d[c] = pair_at(row, p);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Whole blocks of 32 values; returns the pairs written.
    ///
    /// # Safety
    /// The CPU has `avx512f`, `avx512bf16`; `dst.len() * 2 >= src.len()`.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn pairs(src: &[f32], dst: &mut [u32]) -> usize {
        let blocks = (src.len() / 32).min(dst.len() / 16);
        for (s, d) in src
            .chunks_exact(32)
            .zip(dst.chunks_exact_mut(16))
            .take(blocks)
        {
            // SAFETY: 32 floats in, 16 pairs out.
            unsafe {
                let lo = _mm512_loadu_ps(s.as_ptr());
                let hi = _mm512_loadu_ps(s.as_ptr().add(16));
                let v: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo));
                _mm512_storeu_si512(d.as_mut_ptr().cast(), v);
            }
        }
        blocks * 16
    }

    /// `NR` rows of `depth` values, whole blocks of 32 depths: each half of 16 rows converted
    /// to pairs and transposed 16 x 16 in registers. Returns the depth pairs written.
    ///
    /// # Safety
    /// The CPU has `avx512f`, `avx512bf16`; every row is `depth` long, `panel` `NR` per pair.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn pairs_t(rows: &[&[f32]; super::NR], depth: usize, panel: &mut [u32]) -> usize {
        let blocks = depth / 32;
        for pb in 0..blocks {
            for half in 0..2 {
                let mut r = [_mm512_setzero_si512(); 16];
                for (c, v) in r.iter_mut().enumerate() {
                    let row = &rows[half * 16 + c][pb * 32..][..32];
                    // SAFETY: 32 floats.
                    *v = unsafe {
                        std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(
                            _mm512_loadu_ps(row.as_ptr().add(16)),
                            _mm512_loadu_ps(row.as_ptr()),
                        ))
                    };
                }
                let t = transpose16(r);
                for (e, v) in t.into_iter().enumerate() {
                    let d = &mut panel[(pb * 16 + e) * super::NR + half * 16..][..16];
                    // SAFETY: 16 pairs.
                    unsafe { _mm512_storeu_si512(d.as_mut_ptr().cast(), v) };
                }
            }
        }
        blocks * 16
    }

    /// The 16 x 16 transpose of 32-bit elements: `out[c]` lane `r` is `r[r]` lane `c`.
    #[target_feature(enable = "avx512f")]
    fn transpose16(r: [__m512i; 16]) -> [__m512i; 16] {
        // Within 128-bit lanes: 32-bit then 64-bit interleaves gather four rows per lane.
        let mut a = [_mm512_setzero_si512(); 16];
        for g in 0..8 {
            a[2 * g] = _mm512_unpacklo_epi32(r[2 * g], r[2 * g + 1]);
            a[2 * g + 1] = _mm512_unpackhi_epi32(r[2 * g], r[2 * g + 1]);
        }
        // b[4q + e], lane L: rows 4q..4q + 4 at column 4L + e.
        let mut b = [_mm512_setzero_si512(); 16];
        for q in 0..4 {
            let (lo, hi) = (a[4 * q], a[4 * q + 1]);
            let (lo2, hi2) = (a[4 * q + 2], a[4 * q + 3]);
            b[4 * q] = _mm512_unpacklo_epi64(lo, lo2);
            b[4 * q + 1] = _mm512_unpackhi_epi64(lo, lo2);
            b[4 * q + 2] = _mm512_unpacklo_epi64(hi, hi2);
            b[4 * q + 3] = _mm512_unpackhi_epi64(hi, hi2);
        }
        // Then a 4 x 4 transpose of the 128-bit lanes.
        let mut out = [_mm512_setzero_si512(); 16];
        for e in 0..4 {
            let c0 = _mm512_shuffle_i32x4::<0x44>(b[e], b[4 + e]);
            let c1 = _mm512_shuffle_i32x4::<0xEE>(b[e], b[4 + e]);
            let c2 = _mm512_shuffle_i32x4::<0x44>(b[8 + e], b[12 + e]);
            let c3 = _mm512_shuffle_i32x4::<0xEE>(b[8 + e], b[12 + e]);
            out[e] = _mm512_shuffle_i32x4::<0x88>(c0, c2);
            out[4 + e] = _mm512_shuffle_i32x4::<0xDD>(c0, c2);
            out[8 + e] = _mm512_shuffle_i32x4::<0x88>(c1, c3);
            out[12 + e] = _mm512_shuffle_i32x4::<0xDD>(c1, c3);
        }
        out
    }

    /// Whole blocks of 16 columns; returns the columns written.
    ///
    /// # Safety
    /// The CPU has `avx512f`, `avx512bw`, `avx512bf16`; the three slices are equally long.
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    pub unsafe fn interleave(even: &[f32], odd: &[f32], dst: &mut [u32]) -> usize {
        // Word 2c takes even column c (word c of the conversion), word 2c + 1 odd column c.
        let idx = _mm512_set_epi16(
            31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20,
            4, 19, 3, 18, 2, 17, 1, 16, 0,
        );
        let blocks = even.len() / 16;
        for ((e, o), d) in even
            .chunks_exact(16)
            .zip(odd.chunks_exact(16))
            .zip(dst.chunks_exact_mut(16))
        {
            // SAFETY: 16 floats from each row, 16 pairs out.
            unsafe {
                let v: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(
                    _mm512_loadu_ps(o.as_ptr()),
                    _mm512_loadu_ps(e.as_ptr()),
                ));
                _mm512_storeu_si512(d.as_mut_ptr().cast(), _mm512_permutexvar_epi16(idx, v));
            }
        }
        blocks * 16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn awkward() -> Vec<f32> {
        let mut v: Vec<f32> = (0..997)
            .map(|i| ((i as f32) * 0.377).sin() * 10f32.powi(i % 9 - 4))
            .collect();
        v.extend([
            0.0,
            -0.0,
            1.0 + 1.0 / 256.0,
            1.0 + 3.0 / 256.0,
            f32::MAX,
            f32::MIN_POSITIVE,
            1e-39,
            -1e-39,
            f32::NAN,
            f32::from_bits(0x7f80_0001),
            f32::INFINITY,
            f32::NEG_INFINITY,
        ]);
        v
    }

    #[test]
    fn rounding_is_to_nearest_even_with_the_instructions_specials() {
        assert_eq!(bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert_eq!(bf16(f32::MAX), 0x7f80);
        assert_eq!(bf16(-1e-39), 0x8000);
        assert_eq!(bf16(f32::from_bits(0x7f80_0001)), 0x7fc0);
        assert_eq!(bf16(-3.5), 0xc060);
    }

    #[test]
    fn transposed_panels_give_the_portable_bits() {
        let v: Vec<f32> = awkward().into_iter().cycle().take(4000).collect();
        for k in Kernel::available() {
            for (depth, cols) in [(64, 0..NR), (70, 3..3 + NR), (31, 0..5), (1, 2..4)] {
                let s = &v[..cols.end * depth];
                let (mut want, mut got) = (vec![7u32; 40 * NR], vec![7u32; 40 * NR]);
                Kernel::Portable.pairs_t(s, depth, depth, cols.clone(), &mut want);
                k.pairs_t(s, depth, depth, cols.clone(), &mut got);
                assert_eq!(want, got, "{k:?} pairs_t {depth} {cols:?}");
                if depth >= 4 {
                    let (c, row) = (cols.len() - 1, (cols.end - 1) * depth);
                    assert_eq!(got[NR + c], pair(s[row + 2], s[row + 3]));
                }
            }
        }
    }

    #[test]
    fn every_packer_gives_the_portable_bits() {
        let v = awkward();
        for k in Kernel::available() {
            for len in [0, 1, 31, 32, 33, 64, 100, v.len()] {
                let (mut want, mut got) = (vec![7u32; 600], vec![7u32; 600]);
                Kernel::Portable.pairs(&v[..len], &mut want);
                k.pairs(&v[..len], &mut got);
                assert_eq!(want, got, "{k:?} pairs of {len}");
            }
            let (e, o) = v.split_at(v.len() / 2);
            for n in [0, 5, 16, 17, 48, e.len()] {
                let (mut want, mut got) = (vec![7u32; 600], vec![7u32; 600]);
                Kernel::Portable.interleave(&e[..n], Some(o), &mut want);
                k.interleave(&e[..n], Some(o), &mut got);
                assert_eq!(want, got, "{k:?} interleave of {n}");
                k.interleave(&e[..n], None, &mut got);
                assert!(got[..n]
                    .iter()
                    .zip(&e[..n])
                    .all(|(&g, &x)| g == u32::from(bf16(x))));
            }
        }
    }
}
