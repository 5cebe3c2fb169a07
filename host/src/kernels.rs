//! The core's full-grid kernels for the CPU this runs on, chosen once at run time.
//!
//! [`Dispatch::detect`] picks AVX-512, AVX2 or the core's portable kernels. The chunk maxima are
//! written with `std::arch` intrinsics (four independent `max` and four `add` chains, full-width
//! vectors: the portable code runs on 128-bit vectors, and LLVM, left to widen it, merges the
//! chains into one and waits on its latency; both passes also prefetch 4 KiB ahead), and so
//! are the screen of a chunk's blocks against the selection's bar (one compare per block of 16)
//! and the ranking of the chunk maxima (the candidates picked out by vector compares, with
//! AVX-512 compressed out 16 at a time, then ranked by the core's insertion). The confidence's
//! sums are the core's own [`actionmap_core::kernels::exp_sums`] compiled for the wider
//! vectors, so they are the same operations in the same lane order. Either way the results
//! equal the portable kernels', bit for bit (`host/tests/kernels.rs`). The policy server and
//! `trainer` use them through `actionmap-infer`; the controller's host simulator passes them
//! to the controller.

use actionmap_core::kernels::{Kernels, Portable};
use actionmap_core::math::Lanes;
use actionmap_core::target::Blob;
use actionmap_core::{loss, Result};

/// Which kernels run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dispatch {
    /// The core's portable kernels.
    Portable,
    /// AVX2 (256-bit vectors).
    Avx2,
    /// AVX-512F (512-bit vectors).
    Avx512,
}

impl Dispatch {
    /// The widest kernels this CPU runs.
    pub fn detect() -> Dispatch {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Dispatch::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Dispatch::Avx2;
            }
        }
        Dispatch::Portable
    }

    /// Every kernel set this CPU runs, portable first (what the equivalence tests compare).
    pub fn available() -> Vec<Dispatch> {
        let best = Dispatch::detect();
        [Dispatch::Portable, Dispatch::Avx2, Dispatch::Avx512]
            .into_iter()
            .filter(|d| *d <= best)
            .collect()
    }

    /// The name printed by the benchmarks.
    pub fn name(self) -> &'static str {
        match self {
            Dispatch::Portable => "portable",
            Dispatch::Avx2 => "avx2",
            Dispatch::Avx512 => "avx512",
        }
    }

    /// `self` where this CPU runs it, else the portable kernels: a hand-built `Dispatch` is
    /// checked here, so the kernels' unsafe calls never run an instruction the CPU lacks.
    fn checked(self) -> Dispatch {
        if self <= Dispatch::detect() {
            self
        } else {
            Dispatch::Portable
        }
    }
}

impl PartialOrd for Dispatch {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Dispatch {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (*self as u8).cmp(&(*other as u8))
    }
}

impl Kernels for Dispatch {
    fn chunk_maxima(&self, z: &[f32], chunk: usize, maxima: &mut [f32]) -> bool {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::chunk_maxima_avx512(z, chunk, maxima) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::chunk_maxima_avx2(z, chunk, maxima) },
            _ => Portable.chunk_maxima(z, chunk, maxima),
        }
    }

    fn exp_fast_sums(&self, z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes) {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::exp_fast_sums_avx512(z, m, acc, acc_z) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::exp_fast_sums_avx2(z, m, acc, acc_z) },
            _ => Portable.exp_fast_sums(z, m, acc, acc_z),
        }
    }

    fn exp_fast_sum(&self, z: &[f32], m: f32, acc: &mut Lanes) {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::exp_fast_sum_avx512(z, m, acc) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::exp_fast_sum_avx2(z, m, acc) },
            _ => Portable.exp_fast_sum(z, m, acc),
        }
    }

    fn screens_at_once(&self) -> bool {
        self.checked() != Dispatch::Portable
    }

    fn rank_top(&self, cm: &[f32], order: &mut [u16], kk: usize) {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::rank_top_avx512(cm, order, kk) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::rank_top_avx2(cm, order, kk) },
            _ => Portable.rank_top(cm, order, kk),
        }
    }

    fn blocks_reaching(&self, z: &[f32], bar: f32) -> u64 {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::blocks_reaching_avx512(z, bar) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::blocks_reaching_avx2(z, bar) },
            _ => Portable.blocks_reaching(z, bar),
        }
    }
}

/// Clears the upper halves of this thread's vector registers (`vzeroupper`) on a CPU with AVX;
/// nothing elsewhere.
///
/// faer's matrix kernels return with those halves in use, and until they are cleared every
/// legacy-SSE instruction after them (all the portable code: these crates build for baseline
/// x86-64) pays a state-transition penalty: AdamW over the published head's 68 M parameters
/// took 0.117 s after a product against 0.025 s before any (AMD EPYC, AVX-512). The kernels
/// here are compiled with their target features, so the compiler clears the state itself.
/// `actionmap_infer::gemm::matmul` calls this after every product, on every thread.
pub fn clear_upper_state() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX, checked just above.
        unsafe { x86::zero_upper() }
    }
}

impl Dispatch {
    /// The core's [`loss::soft_cross_entropy_grad`] compiled for these kernels' vectors: the
    /// same operations in the same lane order, so the same bits (`host/tests/kernels.rs`), at
    /// less than half the time on the published head's logits with AVX-512 (29 -> 13 ms a
    /// step).
    pub fn soft_cross_entropy_grad(self, z: &mut [f32], q: &Blob, scale: f32) -> Result<f32> {
        match self.checked() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `checked` keeps AVX-512 only where the CPU has it.
            Dispatch::Avx512 => unsafe { x86::soft_cross_entropy_grad_avx512(z, q, scale) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            Dispatch::Avx2 => unsafe { x86::soft_cross_entropy_grad_avx2(z, q, scale) },
            _ => loss::soft_cross_entropy_grad(z, q, scale),
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// `vzeroupper`.
    #[target_feature(enable = "avx")]
    pub unsafe fn zero_upper() {
        _mm256_zeroupper()
    }

    use actionmap_core::kernels::{exp_sum, exp_sums, Kernels, Portable, SCREEN, SCREEN_BLOCKS};
    use actionmap_core::math::{exp_fast, Lanes};
    use actionmap_core::target::Blob;
    use actionmap_core::topk::{lane_floor, Cand, Ranked};
    use actionmap_core::{loss, Result};

    /// How far ahead (floats) the maxima passes ask for the logits they read next: 4 KiB.
    /// An 8-slot chunk (2.2 MB) streams from L3, and the hardware prefetcher alone left the pass
    /// 5-10 % slower (1 KiB and 8 KiB measured about alike; prefetching the next slot's logits
    /// in a burst after a pass made the chunk slower).
    const PF: usize = 1024;

    /// The maximum of a tail too short for a vector (NaNs skipped, as the vectors do), and
    /// whether it is all finite.
    fn scalar_max(tail: &[f32], mut m: f32) -> (f32, bool) {
        let mut finite = true;
        for &x in tail {
            m = if x > m { x } else { m };
            finite &= x.is_finite();
        }
        (m, finite)
    }

    /// Chunk maxima on 512-bit vectors: per chunk four `max` chains; the finiteness probe, four
    /// running sums over all chunks, is finite whenever every element is (else a plain scan
    /// decides, as in the portable kernel). Prefetches [`PF`] floats ahead.
    #[target_feature(enable = "avx512f")]
    pub(super) fn chunk_maxima_avx512(z: &[f32], chunk: usize, maxima: &mut [f32]) -> bool {
        let mut sums = [_mm512_setzero_ps(); 4];
        let mut finite = true;
        for (c, out) in z.chunks(chunk.max(1)).zip(maxima.iter_mut()) {
            let mut mx = [_mm512_set1_ps(f32::NEG_INFINITY); 4];
            let quads = c.chunks_exact(64);
            let rest = quads.remainder();
            for q in quads {
                // A hint, never a load: no address it names needs to be valid.
                for j in 0..4 {
                    _mm_prefetch::<_MM_HINT_T0>(q.as_ptr().wrapping_add(PF + 16 * j) as *const i8);
                }
                for (j, (m, s)) in mx.iter_mut().zip(sums.iter_mut()).enumerate() {
                    // SAFETY: `q` holds 64 floats, so 16 from 16 * j are in bounds.
                    let x = unsafe { _mm512_loadu_ps(q.as_ptr().add(16 * j)) };
                    // max(x, m) is m where x is NaN, as the portable `x > m` select.
                    *m = _mm512_max_ps(x, *m);
                    *s = _mm512_add_ps(*s, x);
                }
            }
            let singles = rest.chunks_exact(16);
            let tail = singles.remainder();
            for v in singles {
                // SAFETY: `v` holds 16 floats.
                let x = unsafe { _mm512_loadu_ps(v.as_ptr()) };
                mx[0] = _mm512_max_ps(x, mx[0]);
                sums[0] = _mm512_add_ps(sums[0], x);
            }
            let m = _mm512_max_ps(_mm512_max_ps(mx[0], mx[1]), _mm512_max_ps(mx[2], mx[3]));
            let (m, ok) = scalar_max(tail, _mm512_reduce_max_ps(m));
            *out = m;
            finite &= ok;
        }
        let s = _mm512_add_ps(
            _mm512_add_ps(sums[0], sums[1]),
            _mm512_add_ps(sums[2], sums[3]),
        );
        // Lanes all finite: x - x is 0 for a finite x and NaN for inf or NaN.
        let probe = _mm512_sub_ps(s, s);
        let sums_finite = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(probe, _mm512_setzero_ps()) == 0xffff;
        finite && (sums_finite || z.iter().all(|x| x.is_finite()))
    }

    /// [`chunk_maxima_avx512`] on 256-bit vectors.
    #[target_feature(enable = "avx2")]
    pub(super) fn chunk_maxima_avx2(z: &[f32], chunk: usize, maxima: &mut [f32]) -> bool {
        let mut sums = [_mm256_setzero_ps(); 4];
        let mut finite = true;
        for (c, out) in z.chunks(chunk.max(1)).zip(maxima.iter_mut()) {
            let mut mx = [_mm256_set1_ps(f32::NEG_INFINITY); 4];
            let quads = c.chunks_exact(32);
            let rest = quads.remainder();
            for q in quads {
                // A hint, never a load: no address it names needs to be valid.
                for j in 0..2 {
                    _mm_prefetch::<_MM_HINT_T0>(q.as_ptr().wrapping_add(PF + 16 * j) as *const i8);
                }
                for (j, (m, s)) in mx.iter_mut().zip(sums.iter_mut()).enumerate() {
                    // SAFETY: `q` holds 32 floats, so 8 from 8 * j are in bounds.
                    let x = unsafe { _mm256_loadu_ps(q.as_ptr().add(8 * j)) };
                    *m = _mm256_max_ps(x, *m);
                    *s = _mm256_add_ps(*s, x);
                }
            }
            let singles = rest.chunks_exact(8);
            let tail = singles.remainder();
            for v in singles {
                // SAFETY: `v` holds 8 floats.
                let x = unsafe { _mm256_loadu_ps(v.as_ptr()) };
                mx[0] = _mm256_max_ps(x, mx[0]);
                sums[0] = _mm256_add_ps(sums[0], x);
            }
            let m = _mm256_max_ps(_mm256_max_ps(mx[0], mx[1]), _mm256_max_ps(mx[2], mx[3]));
            let mut lanes = [0.0f32; 8];
            // SAFETY: `lanes` holds 8 floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), m) };
            let m = lanes
                .iter()
                .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
            let (m, ok) = scalar_max(tail, m);
            *out = m;
            finite &= ok;
        }
        let s = _mm256_add_ps(
            _mm256_add_ps(sums[0], sums[1]),
            _mm256_add_ps(sums[2], sums[3]),
        );
        let probe = _mm256_sub_ps(s, s);
        let ok = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(probe, _mm256_setzero_ps()));
        finite && (ok == 0xff || z.iter().all(|x| x.is_finite()))
    }

    /// Most candidates a vector ranking ([`rank_with`]) collects before it leaves the ranking
    /// to the portable pass (many maxima tied or close to the k-th).
    const RANK_CANDIDATES: usize = 64;

    /// `cm[..]`'s 16 elements from `b` on, `-inf` past its end.
    #[inline(always)]
    fn load_or_min(cm: &[f32], b: usize) -> __m512 {
        let rest = cm.get(b..).unwrap_or(&[]);
        let mask = match rest.len() {
            n if n >= 16 => 0xffff,
            n => (1u16 << n) - 1,
        };
        // SAFETY: the mask selects only the elements `rest` holds; the rest are not read.
        unsafe { _mm512_mask_loadu_ps(_mm512_set1_ps(f32::NEG_INFINITY), mask, rest.as_ptr()) }
    }

    /// [`Kernels::rank_top`] from the candidates `collect` offers to the core's insertion
    /// ([`Ranked`]): every maximum at or above the core's lower bound on the `kk`-th largest
    /// ([`lane_floor`], where the portable ranking starts from), in index order, their count
    /// returned, or `None` past [`RANK_CANDIDATES`]. The portable ranking where that does not
    /// apply: `kk > 16`, too many candidates, or fewer than `kk`. Always inlined, so that it
    /// runs in its caller's vectors.
    #[inline(always)]
    fn rank_with(
        cm: &[f32],
        order: &mut [u16],
        kk: usize,
        collect: impl FnOnce(f32, &mut Ranked) -> Option<usize>,
    ) {
        if kk <= 16 {
            let floor = lane_floor(cm, kk);
            let mut ranked = Ranked::new(kk, floor);
            if collect(floor, &mut ranked).is_some_and(|n| n >= kk) {
                return ranked.write(order);
            }
        }
        Portable.rank_top(cm, order, kk)
    }

    /// [`rank_with`] on 512-bit vectors: the candidates compressed out, 16 compares at a time.
    #[target_feature(enable = "avx512f")]
    pub(super) fn rank_top_avx512(cm: &[f32], order: &mut [u16], kk: usize) {
        rank_with(cm, order, kk, |floor, ranked| {
            let bar = _mm512_set1_ps(floor);
            // Room for one more full vector past the cap: each store writes 16 lanes.
            let mut values = [0.0f32; RANK_CANDIDATES + 16];
            let mut indices = [0u32; RANK_CANDIDATES + 16];
            let mut n = 0usize;
            let mut iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
            for b in (0..cm.len()).step_by(16) {
                let x = load_or_min(cm, b);
                let hits = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(x, bar);
                // Register compresses and plain stores: the memory form is slow on some CPUs.
                let v = values.get_mut(n..).and_then(|v| v.first_chunk_mut::<16>());
                let i = indices.get_mut(n..).and_then(|i| i.first_chunk_mut::<16>());
                if let (Some(v), Some(i)) = (v, i) {
                    // SAFETY: both hold 16 elements.
                    unsafe {
                        _mm512_storeu_ps(v.as_mut_ptr(), _mm512_maskz_compress_ps(hits, x));
                        _mm512_storeu_si512(
                            i.as_mut_ptr().cast(),
                            _mm512_maskz_compress_epi32(hits, iota),
                        );
                    }
                }
                n += hits.count_ones() as usize;
                if n > RANK_CANDIDATES {
                    return None;
                }
                iota = _mm512_add_epi32(iota, _mm512_set1_epi32(16));
            }
            for (&value, &index) in values.iter().zip(&indices).take(n) {
                ranked.offer(Cand { value, index });
            }
            Some(n)
        })
    }

    /// [`rank_with`] on 256-bit vectors. AVX2 has no compress: each block of 8's compare mask
    /// names its candidates, lowest lane first, and they go straight to the insertion, in the
    /// same index order.
    #[target_feature(enable = "avx2")]
    pub(super) fn rank_top_avx2(cm: &[f32], order: &mut [u16], kk: usize) {
        rank_with(cm, order, kk, |floor, ranked| {
            let bar = _mm256_set1_ps(floor);
            let mut n = 0usize;
            for (b, block) in cm.chunks(8).enumerate() {
                let mut hits = match block.first_chunk::<8>() {
                    Some(v) => {
                        // SAFETY: `v` holds 8 floats.
                        let x = unsafe { _mm256_loadu_ps(v.as_ptr()) };
                        _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(x, bar)) as u32
                    }
                    None => block
                        .iter()
                        .enumerate()
                        .fold(0, |m, (l, &x)| m | (u32::from(x >= floor) << l)),
                };
                n += hits.count_ones() as usize;
                if n > RANK_CANDIDATES {
                    return None;
                }
                while hits != 0 {
                    let l = hits.trailing_zeros() as usize;
                    hits &= hits - 1;
                    if let Some(&value) = block.get(l) {
                        let index = (8 * b + l) as u32;
                        ranked.offer(Cand { value, index });
                    }
                }
            }
            Some(n)
        })
    }

    /// The blocks of 16 holding an element `>= bar`: one compare per block on 512-bit vectors.
    #[target_feature(enable = "avx512f")]
    pub(super) fn blocks_reaching_avx512(z: &[f32], bar: f32) -> u64 {
        let b = _mm512_set1_ps(bar);
        reaching(z, bar, |v| {
            // SAFETY: `v` holds 16 floats.
            let x = unsafe { _mm512_loadu_ps(v.as_ptr()) };
            _mm512_cmp_ps_mask::<_CMP_GE_OQ>(x, b) != 0
        })
    }

    /// [`blocks_reaching_avx512`] on 256-bit vectors, two compares per block.
    #[target_feature(enable = "avx2")]
    pub(super) fn blocks_reaching_avx2(z: &[f32], bar: f32) -> u64 {
        let b = _mm256_set1_ps(bar);
        reaching(z, bar, |v| {
            // SAFETY: `v` holds 16 floats, so 8 from 8 are in bounds.
            let (lo, hi) = unsafe {
                (
                    _mm256_loadu_ps(v.as_ptr()),
                    _mm256_loadu_ps(v.as_ptr().add(8)),
                )
            };
            let ge = _mm256_or_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(lo, b),
                _mm256_cmp_ps::<_CMP_GE_OQ>(hi, b),
            );
            _mm256_movemask_ps(ge) != 0
        })
    }

    /// The mask of [`Kernels::blocks_reaching`](actionmap_core::kernels::Kernels), `hit`
    /// deciding each whole block (always inlined, into each kernel's vector code), a plain scan
    /// the short tail.
    #[inline(always)]
    fn reaching(z: &[f32], bar: f32, hit: impl Fn(&[f32; SCREEN]) -> bool) -> u64 {
        let (blocks, tail) = z.as_chunks::<SCREEN>();
        let mut mask = 0u64;
        for (i, v) in blocks.iter().take(SCREEN_BLOCKS).enumerate() {
            mask |= u64::from(hit(v)) << i;
        }
        let t = blocks.len();
        let tail_hit = t < SCREEN_BLOCKS && tail.iter().any(|&x| x >= bar);
        mask | u64::from(tail_hit) << t.min(SCREEN_BLOCKS - 1)
    }

    /// The core's soft cross-entropy gradient, compiled for AVX-512.
    #[target_feature(enable = "avx512f")]
    pub(super) fn soft_cross_entropy_grad_avx512(
        z: &mut [f32],
        q: &Blob,
        scale: f32,
    ) -> Result<f32> {
        loss::soft_cross_entropy_grad(z, q, scale)
    }

    /// The core's soft cross-entropy gradient, compiled for AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) fn soft_cross_entropy_grad_avx2(z: &mut [f32], q: &Blob, scale: f32) -> Result<f32> {
        loss::soft_cross_entropy_grad(z, q, scale)
    }

    /// The core's sums of fast exponentials, compiled for AVX-512.
    #[target_feature(enable = "avx512f")]
    pub(super) fn exp_fast_sums_avx512(z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes) {
        exp_sums(z, m, exp_fast, acc, acc_z);
    }

    /// The core's sums of fast exponentials, compiled for AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) fn exp_fast_sums_avx2(z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes) {
        exp_sums(z, m, exp_fast, acc, acc_z);
    }

    /// The core's sum of fast exponentials, compiled for AVX-512.
    #[target_feature(enable = "avx512f")]
    pub(super) fn exp_fast_sum_avx512(z: &[f32], m: f32, acc: &mut Lanes) {
        exp_sum(z, m, exp_fast, acc);
    }

    /// The core's sum of fast exponentials, compiled for AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) fn exp_fast_sum_avx2(z: &[f32], m: f32, acc: &mut Lanes) {
        exp_sum(z, m, exp_fast, acc);
    }
}
