//! The passes over every logit that dominate decoding and confidence, behind one trait.
//!
//! A top-k decode is one pass computing every chunk's maximum (and proving every logit finite),
//! then a screen of its best chunks' blocks against the selection's bar; a confidence is one
//! pass summing exponentials. [`Portable`] is the core's own version of each, plain Rust that
//! the compiler vectorizes for whatever target it builds (SSE2 on a baseline x86-64); a host
//! may pass a version for its CPU instead (`actionmap-host` picks AVX2 or AVX-512 at run time),
//! which must give the same results: the same maxima and verdict, the same blocks, and the same
//! sums in the same lane order, so a decode or confidence through it is bit-identical.
//!
//! ```
//! use actionmap_core::kernels::{Kernels, Portable};
//! use actionmap_core::math::Lanes;
//! let z = [1.0f32, -2.0, 3.0, 0.5];
//! let mut maxima = [0.0f32; 2];
//! assert!(Portable.chunk_maxima(&z, 2, &mut maxima));
//! assert_eq!(maxima, [1.0, 3.0]);
//! let (mut acc, mut acc_z) = (Lanes::default(), Lanes::default());
//! Portable.exp_fast_sums(&z, 3.0, &mut acc, &mut acc_z);
//! assert!((acc.total() - (1.0 + (-2.0f32).exp() + (-5.0f32).exp() + (-2.5f32).exp())).abs() < 1e-6);
//! let mut grid = [0.0f32; 40];
//! grid[37] = 2.0;
//! assert_eq!(Portable.blocks_reaching(&grid, 1.5), 0b100);
//! ```

use crate::math::{self, Lanes};

/// Elements a confidence pass sums per block: exponentials formed first, then summed in eight
/// lanes, so both loops vectorize (one running sum cannot: each add waits on the last). Lane
/// `i % 8` of a block takes its element `i`, so any split into whole blocks sums alike.
pub const BLOCK: usize = 256;

/// The full-grid passes of the decoders and of the confidence.
pub trait Kernels {
    /// Writes the maximum of each `chunk`-element piece of `z` (the last may be shorter) to
    /// `maxima`, one per piece, and returns whether every element of `z` is finite. NaNs are
    /// skipped by the maxima (the verdict reports them); `chunk` is a multiple of 16.
    fn chunk_maxima(&self, z: &[f32], chunk: usize, maxima: &mut [f32]) -> bool;

    /// For every `x` of `z`: adds `e = math::exp_fast(x - m)` to `acc` and `e * (x - m)` (0
    /// where `e` is 0) to `acc_z`, element `i` to lane `i % 8`, in order.
    fn exp_fast_sums(&self, z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes);

    /// [`Kernels::exp_fast_sums`]'s `acc` alone (the peak mass's normalizer, without the
    /// entropy's sum): the same lanes, to the bit.
    fn exp_fast_sum(&self, z: &[f32], m: f32, acc: &mut Lanes);

    /// The blocks of [`SCREEN`] elements of `z` holding an element `>= bar`: bit `b` for
    /// `z[SCREEN * b..]` (the last block may be shorter); `z` holds at most
    /// [`SCREEN_BLOCKS`] blocks (the rest is not screened).
    fn blocks_reaching(&self, z: &[f32], bar: f32) -> u64;

    /// Whether [`Kernels::blocks_reaching`] compares a block in about one instruction (wide
    /// vectors), so that a top-k visit screens a chunk's blocks in one call; otherwise (the
    /// portable kernels on an MCU, a compare per element) it screens each block as it comes,
    /// against the bar as it rises, and stops early. The selection is the same either way.
    fn screens_at_once(&self) -> bool {
        false
    }

    /// Writes to `order[..kk]` the indices of the `kk` largest of `cm` (ties: lower index
    /// first), best first; `kk` is at most 32 and below `cm.len()`, and `cm` is finite. The
    /// portable kernels rank in one streaming pass; a host's may collect the candidates with
    /// wider vectors and rank them through [`crate::topk::Ranked`]: the order is the same.
    fn rank_top(&self, cm: &[f32], order: &mut [u16], kk: usize) {
        crate::topk::rank_streaming(cm, order, kk);
    }
}

/// Elements per block of [`Kernels::blocks_reaching`]: one 512-bit vector.
pub const SCREEN: usize = 16;
/// Blocks [`Kernels::blocks_reaching`] screens at once: one bit each in a `u64`.
pub const SCREEN_BLOCKS: usize = 64;

/// The core's own kernels: portable Rust, the reference for every other implementation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Portable;

impl Kernels for Portable {
    fn chunk_maxima(&self, z: &[f32], chunk: usize, maxima: &mut [f32]) -> bool {
        let mut sums = math::SumProbe::default();
        for (c, m) in z.chunks(chunk.max(1)).zip(maxima.iter_mut()) {
            let (cm, s) = math::max_and_sum(c);
            *m = cm;
            math::add_probe(&mut sums, &s);
        }
        math::all_finite(z, &sums)
    }

    fn exp_fast_sums(&self, z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes) {
        exp_sums(z, m, math::exp_fast, acc, acc_z);
    }

    fn exp_fast_sum(&self, z: &[f32], m: f32, acc: &mut Lanes) {
        exp_sum(z, m, math::exp_fast, acc);
    }

    fn blocks_reaching(&self, z: &[f32], bar: f32) -> u64 {
        z.chunks(SCREEN)
            .take(SCREEN_BLOCKS)
            .enumerate()
            .fold(0, |mask, (b, block)| {
                let hit = block.iter().fold(false, |hit, &x| hit | (x >= bar));
                mask | (u64::from(hit) << b)
            })
    }
}

/// [`Kernels::exp_fast_sums`] with any exponential `exp`. Always inlined, so that a host
/// kernel compiled for wider vectors (`#[target_feature]`) runs this very code, vectorized for
/// its CPU: the same operations per element and the same lane order, so the same sums.
#[inline(always)]
pub fn exp_sums(z: &[f32], m: f32, exp: impl Fn(f32) -> f32, acc: &mut Lanes, acc_z: &mut Lanes) {
    let mut buf = [0.0f32; BLOCK];
    for c in z.chunks(BLOCK) {
        let e = exponentials(c, m, &exp, &mut buf);
        acc.add(e);
        for (e, &x) in e.iter_mut().zip(c) {
            *e = weighted(*e, x - m);
        }
        acc_z.add(e);
    }
}

/// [`exp_sums`]'s `acc` alone, the same lanes to the bit: [`Kernels::exp_fast_sum`] with any
/// exponential `exp`, always inlined for the same reason.
#[inline(always)]
pub fn exp_sum(z: &[f32], m: f32, exp: impl Fn(f32) -> f32, acc: &mut Lanes) {
    let mut buf = [0.0f32; BLOCK];
    for c in z.chunks(BLOCK) {
        acc.add(exponentials(c, m, &exp, &mut buf));
    }
}

/// `e^(x - m)` of a block `c` into the front of `buf`: formed in one loop and summed in the
/// next, so that both vectorize (the lanes of one running sum wait on each other).
#[inline(always)]
fn exponentials<'b>(
    c: &[f32],
    m: f32,
    exp: impl Fn(f32) -> f32,
    buf: &'b mut [f32; BLOCK],
) -> &'b mut [f32] {
    let e = buf.get_mut(..c.len()).unwrap_or_default();
    for (e, &x) in e.iter_mut().zip(c) {
        *e = exp(x - m);
    }
    e
}

/// `e * d`, or 0 where the weight `e` underflowed: that keeps out `0 * -inf`, the NaN of
/// logits more than `f32::MAX` apart.
#[inline(always)]
fn weighted(e: f32, d: f32) -> f32 {
    if e > 0.0 {
        e * d
    } else {
        0.0
    }
}
