//! Allocation-free top-k selection with a bounded worst case, and hard argmax.
//!
//! One streaming pass computes the maximum of every chunk of 256 (or more) logits and checks that
//! all are finite (a [`Kernels`] pass, the host's CPU-specific one if it passes one). The k-th
//! largest chunk maximum is a lower bound on the k-th largest logit, so only the chunks ranked in
//! the top k by their maximum (ties: lower chunk first) can hold a winner, and no logit below
//! that bound can. The chunks are ranked in one screened pass over their maxima, started from a
//! bound on the k-th of them (a selection for k > 32; a host's kernels may rank with wider
//! vectors, [`Kernels::rank_top`], in the same order), then visited best first, into a k-element
//! min-heap: a chunk is skipped as soon as its maximum cannot beat the heap's worst entry; in the
//! first chunk visited, the block of 16 holding its maximum goes first, and every block that
//! cannot beat the heap's bar costs one vector comparison (on the host, one kernel pass
//! finds them for the whole chunk: [`Kernels::blocks_reaching`]). The cost is one vectorized
//! pass plus `O(M k + k log k + k * chunk * log k)` for `M` chunks, whatever the ordering:
//! ascending, descending and all-equal inputs cost about what random ones do (the decode
//! benchmark, `bash bench/decode.sh`, measures it). Ties are broken by the lower index, so the
//! selected set is that of a stable descending sort.
//!
//! ```
//! use actionmap_core::topk::{argmax, TopK};
//! let z = [0.5_f32, 3.0, -1.0, 3.0, 2.0];
//! let mut top = TopK::<4, 16>::new();
//! let best: Vec<u32> = top.select_sorted(&z, 3)?.iter().map(|c| c.index).collect();
//! assert_eq!(best, [1, 3, 4]);
//! assert_eq!(argmax(&z)?, 1);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use core::cmp::Ordering;

use crate::error::{Error, Result, What};
use crate::kernels::{Kernels, Portable, SCREEN, SCREEN_BLOCKS};
use crate::math;

/// Default capacity of a [`TopK`]: the largest k of the paper's ablation is 1000.
pub const MAX_TOPK: usize = 1024;
/// Default chunk-table capacity of a [`TopK`]; 4096 chunks of 256 cover 2^20 voxels, four 64^3
/// grids (larger grids use longer chunks).
pub const MAX_CHUNKS: usize = 4096;
/// Shortest chunk: long enough that the maximum pass runs at full vector throughput.
const MIN_CHUNK: usize = 256;
/// Logits screened at once when a chunk is visited.
const BLOCK: usize = SCREEN;
/// Logits of a chunk screened in one [`Kernels::blocks_reaching`] call.
const SECTION: usize = SCREEN * SCREEN_BLOCKS;
/// Largest k whose chunks are ranked by [`rank_streaming`] rather than a selection.
const STREAM_RANK: usize = 32;

/// One selected logit: its value and flat index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cand {
    /// The logit.
    pub value: f32,
    /// Its flat index in the grid.
    pub index: u32,
}

/// `a` ranks before `b`: larger value, then lower index.
#[inline]
fn better(a: Cand, b: Cand) -> bool {
    a.value > b.value || (a.value == b.value && a.index < b.index)
}

/// The selection order: `a` before `b` when larger, or equal at a lower index.
pub fn rank(a: Cand, b: Cand) -> Ordering {
    if better(a, b) {
        Ordering::Less
    } else if better(b, a) {
        Ordering::Greater
    } else {
        Ordering::Equal
    }
}

/// Reusable scratch for selecting up to `K` of the largest logits from grids of up to
/// `M * 256` voxels (more with larger chunks); about `8 K + 6 M` bytes, no allocation.
#[derive(Debug, Clone)]
pub struct TopK<const K: usize = MAX_TOPK, const M: usize = MAX_CHUNKS> {
    heap: [Cand; K],
    len: usize,
    chunk_max: [f32; M],
    order: [u16; M],
    pass: Pass,
    phase: Phase,
}

/// The sizes of the selection in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pass {
    n: usize,
    k: usize,
    chunk: usize,
    n_chunks: usize,
    /// Chunks ranked (known after the ranking).
    kk: usize,
    /// The k-th best chunk maximum (known after the ranking).
    floor: f32,
}

/// Where a resumable selection is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Not started, or failed.
    Idle,
    /// Chunk maxima computed up to chunk `next`.
    Maxima { next: usize },
    /// The maxima are in; the chunks are ranked next.
    Rank,
    /// Ranked chunks visited up to rank `next`.
    Visit { next: usize },
    /// The selection is complete.
    Done,
}

impl<const K: usize, const M: usize> Default for TopK<K, M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const K: usize, const M: usize> TopK<K, M> {
    /// Empty scratch.
    pub const fn new() -> Self {
        TopK {
            heap: [Cand {
                value: 0.0,
                index: 0,
            }; K],
            len: 0,
            chunk_max: [0.0; M],
            order: [0; M],
            pass: Pass {
                n: 0,
                k: 0,
                chunk: MIN_CHUNK,
                n_chunks: 0,
                kk: 0,
                floor: f32::NEG_INFINITY,
            },
            phase: Phase::Idle,
        }
    }

    /// The `k` largest logits of `z` (ties: lower index first), in no particular order.
    pub fn select(&mut self, z: &[f32], k: usize) -> Result<&[Cand]> {
        self.select_with(z, k, &Portable)
    }

    /// [`TopK::select`] with `kernels` computing the chunk maxima (the same selection): the
    /// resumable pass ([`TopK::start`], [`TopK::advance_with`]) run to its end in one go.
    pub fn select_with(&mut self, z: &[f32], k: usize, kernels: &impl Kernels) -> Result<&[Cand]> {
        self.start(z.len(), k)?;
        while !self.advance_with(z, usize::MAX, kernels)? {}
        Ok(self.selected())
    }

    /// Starts a resumable selection of the `k` largest of `n` logits; [`TopK::advance`] then
    /// runs it a bounded number of logits at a time, and [`TopK::selected`] holds the result.
    pub fn start(&mut self, n: usize, k: usize) -> Result<()> {
        self.phase = Phase::Idle;
        if k == 0 {
            return Err(Error::InvalidParameter {
                name: "k",
                value: 0.0,
            });
        }
        let max = K.min(n).min(u32::MAX as usize);
        if k > max {
            return Err(Error::TopKTooLarge { k, max });
        }
        let chunk = chunk_size(n, M.min(usize::from(u16::MAX)));
        self.pass = Pass {
            n,
            k,
            chunk,
            n_chunks: n.div_ceil(chunk),
            kk: 0,
            floor: f32::NEG_INFINITY,
        };
        self.len = 0;
        self.phase = Phase::Maxima { next: 0 };
        Ok(())
    }

    /// Runs the selection [`TopK::start`] began over `z` by at least one step of at most about
    /// `bins` logits (whole chunks of 256 or more): the chunk maxima, then the ranking of the
    /// chunks (one step), then the visits of the ranked chunks; returns whether it is done.
    pub fn advance(&mut self, z: &[f32], bins: usize) -> Result<bool> {
        self.advance_with(z, bins, &Portable)
    }

    /// [`TopK::advance`] with `kernels` computing the chunk maxima (the same selection).
    pub fn advance_with(&mut self, z: &[f32], bins: usize, kernels: &impl Kernels) -> Result<bool> {
        let Pass {
            n,
            k,
            chunk,
            n_chunks,
            kk,
            floor,
        } = self.pass;
        if self.phase != Phase::Idle && z.len() != n {
            self.phase = Phase::Idle;
            return Err(Error::Length {
                what: What::Logits,
                expected: n,
                actual: z.len(),
            });
        }
        let steps = (bins / chunk).max(1);
        match self.phase {
            Phase::Idle => Err(Error::InvalidParameter {
                name: "top-k pass (not started)",
                value: 0.0,
            }),
            // Pass 1: every chunk's maximum, and whether every logit is finite.
            Phase::Maxima { next } => {
                let end = next.saturating_add(steps).min(n_chunks);
                let from = next * chunk;
                let part = z.get(from..(end * chunk).min(n)).unwrap_or_default();
                let maxima = self.chunk_max.get_mut(next..end).unwrap_or_default();
                if !kernels.chunk_maxima(part, chunk, maxima) {
                    self.phase = Phase::Idle;
                    return Err(match math::first_non_finite(part, What::Logits) {
                        Error::NonFinite { what, index } => Error::NonFinite {
                            what,
                            index: from + index,
                        },
                        e => e,
                    });
                }
                self.phase = if end == n_chunks {
                    Phase::Rank
                } else {
                    Phase::Maxima { next: end }
                };
                Ok(false)
            }
            Phase::Rank => {
                self.rank_chunks(kernels);
                self.phase = Phase::Visit { next: 0 };
                Ok(false)
            }
            // Pass 3: visit the ranked chunks best first into the heap.
            Phase::Visit { next } => {
                let (mut p, mut spent) = (next, 0usize);
                while p < kk && (p == next || spent < bins) {
                    let c = self.order.get(p).map_or(0, |&c| usize::from(c));
                    spent = spent.saturating_add(self.visit(z, c, (chunk, k, floor), kernels));
                    p += 1;
                }
                let done = p >= kk;
                self.phase = if done {
                    Phase::Done
                } else {
                    Phase::Visit { next: p }
                };
                Ok(done)
            }
            Phase::Done => Ok(true),
        }
    }

    /// Pass 2: ranks the chunks by their maximum; only the best k can hold winners. The k
    /// best chunks each hold a logit >= the k-th best chunk maximum, so no logit below it can
    /// be selected: that is the visits' floor.
    fn rank_chunks(&mut self, kernels: &impl Kernels) {
        let Pass { k, n_chunks, .. } = self.pass;
        let kk = k.min(n_chunks);
        let cm = self.chunk_max.get(..n_chunks).unwrap_or(&[]);
        let order = self.order.get_mut(..n_chunks).unwrap_or(&mut []);
        if kk < n_chunks && kk <= STREAM_RANK {
            kernels.rank_top(cm, order, kk);
        } else {
            let key = |c: u16| Cand {
                value: cm.get(usize::from(c)).copied().unwrap_or(f32::NEG_INFINITY),
                index: u32::from(c),
            };
            for (i, o) in order.iter_mut().enumerate() {
                *o = i as u16;
            }
            if kk < n_chunks {
                order.select_nth_unstable_by(kk - 1, |&a, &b| rank(key(a), key(b)));
            }
            let prefix = order.get_mut(..kk).unwrap_or(&mut []);
            prefix.sort_unstable_by(|&a, &b| rank(key(a), key(b)));
        }
        self.pass.floor = match self.order.get(kk.saturating_sub(1)) {
            Some(&c) if kk == k => self
                .chunk_max
                .get(usize::from(c))
                .copied()
                .unwrap_or(f32::NEG_INFINITY),
            _ => f32::NEG_INFINITY,
        };
        // No chunk outside the ranking can hold a winner, even on ties: the k ranked chunks'
        // maxima are k logits at least as large as any of its logits, each at a lower index
        // when equal (ranked chunks tied at the k-th maximum precede it).
        self.pass.kk = kk;
        self.len = 0;
    }

    /// Whether the pass [`TopK::start`] began is through ([`TopK::selected`] holds its result).
    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// Like [`TopK::select`], sorted best first.
    pub fn select_sorted(&mut self, z: &[f32], k: usize) -> Result<&[Cand]> {
        self.select(z, k)?;
        let sel = self.heap.get_mut(..self.len).unwrap_or(&mut []);
        sel.sort_unstable_by(|&a, &b| rank(a, b));
        Ok(sel)
    }

    /// The entries of the last selection.
    pub fn selected(&self) -> &[Cand] {
        self.heap.get(..self.len).unwrap_or(&[])
    }

    /// The entries of the last selection, to reorder in place (the next selection overwrites
    /// them).
    pub fn selected_mut(&mut self) -> &mut [Cand] {
        self.heap.get_mut(..self.len).unwrap_or(&mut [])
    }

    fn worst(&self) -> Cand {
        self.heap.first().copied().unwrap_or(Cand {
            value: f32::NEG_INFINITY,
            index: u32::MAX,
        })
    }

    /// Offers chunk `c`'s logits that are >= `floor` to the heap, screening its blocks of
    /// [`BLOCK`] logits so that only those that can enter it are visited (in one kernel pass
    /// when `kernels` screen at once); returns how many logits it screened (0 when the chunk's
    /// maximum cannot enter).
    fn visit(
        &mut self,
        z: &[f32],
        c: usize,
        (chunk, k, floor): (usize, usize, f32),
        kernels: &impl Kernels,
    ) -> usize {
        let start = c * chunk;
        let head = Cand {
            value: self.chunk_max.get(c).copied().unwrap_or(f32::NEG_INFINITY),
            index: start as u32,
        };
        if self.len == k && !better(head, self.worst()) {
            return 0;
        }
        let end = (start + chunk).min(z.len());
        let logits = z.get(start..end).unwrap_or(&[]);
        if kernels.screens_at_once() {
            self.visit_screened(logits, start, head.value, (k, floor), kernels);
        } else {
            self.visit_blocks(logits, start, head.value, k, floor);
        }
        logits.len()
    }

    /// [`TopK::visit`] block by block, each screened against the bar as it stands, most for one
    /// vector comparison: into an empty heap, the block holding the chunk's maximum `max`
    /// first (the heap then fills with the chunk's best logits whatever their order, and the
    /// other blocks mostly fail the screen); after that the blocks go in order. Once the heap
    /// is full few logits of a chunk beat its worst entry, and while it fills a later chunk
    /// mostly holds only its maximum above the floor, so seeking that block first would cost a
    /// second screen of the chunk for nothing (4-9 % of a decode of noisy logits).
    fn visit_blocks(&mut self, logits: &[f32], start: usize, max: f32, k: usize, floor: f32) {
        // Whole blocks, so that each screen is a fixed run of vector compares; only the last
        // chunk of a grid whose size is not a multiple of 16 has a shorter tail, block `whole`.
        let blocks = logits.chunks_exact(BLOCK);
        let (tail, whole) = (blocks.remainder(), blocks.len());
        let tail_base = start + whole * BLOCK;
        let first = (self.len == 0).then(|| {
            let f = blocks.clone().position(|b| holds(b, max));
            f.unwrap_or(whole)
        });
        match first.map(|f| (f, blocks.clone().nth(f))) {
            Some((f, Some(b))) => self.screen(b, start + f * BLOCK, k, floor),
            Some((_, None)) => self.screen(tail, tail_base, k, floor),
            None => {}
        }
        for (b, block) in blocks.enumerate() {
            if Some(b) != first {
                self.screen(block, start + b * BLOCK, k, floor);
            }
        }
        if first != Some(whole) {
            self.screen(tail, tail_base, k, floor);
        }
    }

    /// [`TopK::visit`] with the blocks that reach the bar found by one kernel pass per
    /// [`SECTION`]: the blocks [`TopK::visit_blocks`] offers, in its order (a block it offers
    /// reaches the bar as it stood when the section began), so the same heap.
    fn visit_screened(
        &mut self,
        logits: &[f32],
        start: usize,
        max: f32,
        (k, floor): (usize, f32),
        kernels: &impl Kernels,
    ) {
        let sections = logits.chunks(SECTION);
        let first = if self.len == 0 {
            sections.clone().enumerate().find_map(|(s, section)| {
                let hits = kernels.blocks_reaching(section, max);
                (hits != 0).then(|| s * SCREEN_BLOCKS + hits.trailing_zeros() as usize)
            })
        } else {
            None
        };
        if let Some(f) = first {
            self.screen_at(logits, start, f, k, floor);
        }
        for (s, section) in sections.enumerate() {
            // The bar only rises as the heap takes logits, so a block below it now stays below.
            let mut hits = kernels.blocks_reaching(section, self.bar(k, floor).0);
            while hits != 0 {
                let b = s * SCREEN_BLOCKS + hits.trailing_zeros() as usize;
                hits &= hits - 1;
                if Some(b) != first {
                    self.screen_at(logits, start, b, k, floor);
                }
            }
        }
    }

    /// [`TopK::screen`] of block `b` of a chunk's `logits` (the chunk's first logit at index
    /// `start`): a whole block as a fixed run of compares, a grid's short tail as it is.
    #[inline(always)]
    fn screen_at(&mut self, logits: &[f32], start: usize, b: usize, k: usize, floor: f32) {
        let from = b * BLOCK;
        let rest = logits.get(from..).unwrap_or(&[]);
        match rest.first_chunk::<BLOCK>() {
            Some(block) => self.screen(block, start + from, k, floor),
            None => self.screen(rest, start + from, k, floor),
        }
    }

    /// What a logit must beat to enter the heap, as `(value, index)`: while the heap fills, be
    /// >= `floor`; then rank before the worst entry.
    fn bar(&self, k: usize, floor: f32) -> (f32, u32) {
        if self.len == k {
            let w = self.worst();
            (w.value, w.index)
        } else {
            (floor, u32::MAX)
        }
    }

    /// Offers a block (its first logit at `base`) if any of its logits can enter the heap.
    #[inline(always)]
    fn screen(&mut self, block: &[f32], base: usize, k: usize, floor: f32) {
        let (bar, bar_index) = self.bar(k, floor);
        if beats(block, base, bar, bar_index) {
            self.offer_all(block, base, k, floor);
        }
    }

    fn offer_all(&mut self, logits: &[f32], base: usize, k: usize, floor: f32) {
        for (j, &value) in logits.iter().enumerate() {
            if value >= floor {
                self.offer(
                    Cand {
                        value,
                        index: (base + j) as u32,
                    },
                    k,
                );
            }
        }
    }

    #[inline]
    fn offer(&mut self, cand: Cand, k: usize) {
        if self.len < k {
            if let Some(slot) = self.heap.get_mut(self.len) {
                *slot = cand;
                self.len += 1;
                self.sift_up(self.len - 1);
            }
        } else if better(cand, self.worst()) {
            if let Some(root) = self.heap.first_mut() {
                *root = cand;
            }
            self.sift_down();
        }
    }

    /// Restores the heap (worst entry at the root) after a push at `i`.
    fn sift_up(&mut self, mut i: usize) {
        while i > 0 {
            let parent = (i - 1) / 2;
            match (self.heap.get(parent), self.heap.get(i)) {
                (Some(&p), Some(&c)) if better(p, c) => {
                    self.heap.swap(parent, i);
                    i = parent;
                }
                _ => break,
            }
        }
    }

    /// Restores the heap after the root was replaced.
    fn sift_down(&mut self) {
        let heap = self.heap.get_mut(..self.len).unwrap_or(&mut []);
        let mut i = 0;
        loop {
            let mut worst = i;
            for child in [2 * i + 1, 2 * i + 2] {
                if let (Some(&w), Some(&c)) = (heap.get(worst), heap.get(child)) {
                    if better(w, c) {
                        worst = child;
                    }
                }
            }
            if worst == i {
                return;
            }
            heap.swap(i, worst);
            i = worst;
        }
    }
}

/// The best `kk` (at most 32) of the candidates offered so far that are at least `floor`, best
/// first: the chunk ranking's insertion, shared by the portable ranking and a host's.
#[derive(Debug, Clone)]
pub struct Ranked {
    ranked: [Cand; STREAM_RANK],
    len: usize,
    kk: usize,
    floor: f32,
}

impl Ranked {
    /// Nothing ranked yet, keeping the best `kk` (capped at 32) of those `>= floor`.
    pub fn new(kk: usize, floor: f32) -> Self {
        Ranked {
            ranked: [NONE; STREAM_RANK],
            len: 0,
            kk: kk.min(STREAM_RANK),
            floor,
        }
    }

    /// What a candidate must beat to enter: the floor (ties enter), then, once there are `kk`,
    /// the `kk`-th so far.
    pub fn bar(&self) -> Cand {
        match self.len == self.kk {
            true => self
                .ranked
                .get(self.kk.wrapping_sub(1))
                .copied()
                .unwrap_or(NONE),
            false => Cand {
                value: self.floor,
                index: u32::MAX,
            },
        }
    }

    /// Takes `cand` if it beats the bar.
    #[inline]
    pub fn offer(&mut self, cand: Cand) {
        let kk = self.kk;
        if kk == 0 || !better(cand, self.bar()) {
            return;
        }
        let ranked = self.ranked.get_mut(..kk).unwrap_or(&mut []);
        let mut p = self.len.min(kk - 1);
        self.len = (self.len + 1).min(kk);
        while let Some(&prev) = p.checked_sub(1).and_then(|q| ranked.get(q)) {
            if !better(cand, prev) {
                break;
            }
            if let Some(r) = ranked.get_mut(p) {
                *r = prev;
            }
            p -= 1;
        }
        if let Some(r) = ranked.get_mut(p) {
            *r = cand;
        }
    }

    /// Writes the ranked indices, best first, to `order`.
    pub fn write(&self, order: &mut [u16]) {
        let ranked = self.ranked.get(..self.len).unwrap_or(&[]);
        for (o, r) in order.iter_mut().zip(ranked) {
            *o = r.index as u16;
        }
    }
}

/// No candidate: below every logit.
const NONE: Cand = Cand {
    value: f32::NEG_INFINITY,
    index: u32::MAX,
};

/// Fills `order[..kk]` with the `kk` chunks of largest maximum `cm` (ties: lower index), best
/// first, by insertion in one pass. The maxima are screened [`BLOCK`] at a time against the
/// current `kk`-th, so most cost a vector comparison; the blocks are taken alternately from both
/// ends, so that ascending and descending maxima alike meet their best chunks early. The worst
/// case is `O(M * kk)`, which is why it is used for small `kk` only.
pub(crate) fn rank_streaming(cm: &[f32], order: &mut [u16], kk: usize) {
    // Nothing below the bar can rank: at first a lower bound on the kk-th largest maximum, then
    // the kk-th so far.
    let mut ranked = Ranked::new(kk, lane_floor(cm, kk));
    let n_blocks = cm.len().div_ceil(BLOCK);
    let (mut front, mut back) = (0, n_blocks);
    while front < back {
        let b = if (front + n_blocks - back) % 2 == 0 {
            front += 1;
            front - 1
        } else {
            back -= 1;
            back
        };
        let base = b * BLOCK;
        let block = cm.get(base..(base + BLOCK).min(cm.len())).unwrap_or(&[]);
        let bar = ranked.bar();
        if !beats(block, base, bar.value, bar.index) {
            continue;
        }
        for (j, &value) in block.iter().enumerate() {
            ranked.offer(Cand {
                value,
                index: (base + j) as u32,
            });
        }
    }
    ranked.write(order);
}

/// Whether `value` is in `block` (one branch-free, vectorized pass).
#[inline(always)]
fn holds(block: &[f32], value: f32) -> bool {
    block.iter().fold(false, |hit, &x| hit | (x == value))
}

/// A lower bound on the `kk`-th largest of `cm` (minus infinity for `kk` > [`BLOCK`]): the
/// `kk`-th largest of its lanes' maxima, lane `l` holding every `cm[BLOCK * b + l]`. Those are
/// `kk` distinct elements at least that large; on random maxima few others reach it, so the
/// ranking inserts about `kk` of them, not `kk ln(M / kk)`.
pub fn lane_floor(cm: &[f32], kk: usize) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; BLOCK];
    for block in cm.chunks(BLOCK) {
        for (l, &x) in lanes.iter_mut().zip(block) {
            *l = if x > *l { x } else { *l };
        }
    }
    lanes
        .iter()
        .copied()
        .filter(|&v| lanes.iter().filter(|&&w| w >= v).count() >= kk)
        .fold(f32::NEG_INFINITY, |a, v| if v > a { v } else { a })
}

/// Whether any of `values`, the first at index `base`, ranks before `(bar, bar_index)`: is
/// larger, or equal at a lower index (every index of the block is >= base). One branch-free,
/// vectorized pass.
#[inline(always)]
fn beats(values: &[f32], base: usize, bar: f32, bar_index: u32) -> bool {
    let ties = base < bar_index as usize;
    values
        .iter()
        .fold(false, |hit, &x| hit | (x > bar) | (ties & (x == bar)))
}

/// The smallest power-of-two chunk length (at least 256) that keeps the chunk count within
/// `max_chunks`.
fn chunk_size(n: usize, max_chunks: usize) -> usize {
    let mut chunk = MIN_CHUNK;
    while n.div_ceil(chunk) > max_chunks && chunk < n {
        chunk = chunk.saturating_mul(2);
    }
    chunk
}

/// Flat index of the largest logit (the lowest such index on ties); errors on NaN/inf or an
/// empty slice.
pub fn argmax(z: &[f32]) -> Result<usize> {
    let m = math::max_finite(z, What::Logits)?;
    z.iter().position(|&x| x == m).ok_or(Error::Length {
        what: What::Logits,
        expected: 1,
        actual: 0,
    })
}
