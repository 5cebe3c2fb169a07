//! Allocation-free top-k selection with a bounded worst case, and hard argmax.
//!
//! One streaming pass computes the maximum of every chunk of 64 (or more) logits and checks that
//! all are finite. The k-th largest chunk maximum is a lower bound on the k-th largest logit, so
//! only the chunks ranked in the top k by their maximum, plus chunks tied with the k-th, can hold
//! a winner. They are visited best first, into a k-element min-heap, and a chunk is skipped as
//! soon as its maximum cannot beat the heap's worst entry. The cost is one vectorized pass plus
//! `O(M + k log k + k * chunk * log k)` for `M` chunks, whatever the ordering: ascending,
//! descending and all-equal inputs cost about what random ones do. Ties are broken by the lower
//! index, so the selected set is that of a stable descending sort.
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
use crate::math;

/// Default capacity of a [`TopK`]: the largest k of the paper's ablation is 1000.
pub const MAX_TOPK: usize = 1024;
/// Default chunk-table capacity of a [`TopK`]; 4096 chunks of 64 cover a 64^3 grid.
pub const MAX_CHUNKS: usize = 4096;
const MIN_CHUNK: usize = 64;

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

fn rank(a: Cand, b: Cand) -> Ordering {
    if better(a, b) {
        Ordering::Less
    } else if better(b, a) {
        Ordering::Greater
    } else {
        Ordering::Equal
    }
}

/// Reusable scratch for selecting up to `K` of the largest logits from grids of up to
/// `M * 64` voxels (more with larger chunks); about `8 K + 6 M` bytes, no allocation.
#[derive(Debug, Clone)]
pub struct TopK<const K: usize = MAX_TOPK, const M: usize = MAX_CHUNKS> {
    heap: [Cand; K],
    len: usize,
    chunk_max: [f32; M],
    order: [u16; M],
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
        }
    }

    /// The `k` largest logits of `z` (ties: lower index first), in no particular order.
    pub fn select(&mut self, z: &[f32], k: usize) -> Result<&[Cand]> {
        if k == 0 {
            return Err(Error::InvalidParameter {
                name: "k",
                value: 0.0,
            });
        }
        let max = K.min(z.len()).min(u32::MAX as usize);
        if k > max {
            return Err(Error::TopKTooLarge { k, max });
        }
        let chunk = chunk_size(z.len(), M.min(usize::from(u16::MAX)));
        let n_chunks = z.len().div_ceil(chunk);

        // Pass 1: every chunk's maximum, checking finiteness on the way.
        for (c, m) in z.chunks(chunk).zip(self.chunk_max.iter_mut()) {
            *m = math::lane_max(c).ok_or_else(|| math::first_non_finite(z, What::Logits))?;
        }

        // Pass 2: rank the chunks by their maximum; only the best k can hold winners.
        let cm = &self.chunk_max;
        let key = |c: u16| Cand {
            value: cm.get(usize::from(c)).copied().unwrap_or(f32::NEG_INFINITY),
            index: u32::from(c),
        };
        let order = self.order.get_mut(..n_chunks).unwrap_or(&mut []);
        for (i, o) in order.iter_mut().enumerate() {
            *o = i as u16;
        }
        let kk = k.min(n_chunks);
        if kk < n_chunks {
            order.select_nth_unstable_by(kk - 1, |&a, &b| rank(key(a), key(b)));
        }
        let prefix = order.get_mut(..kk).unwrap_or(&mut []);
        prefix.sort_unstable_by(|&a, &b| rank(key(a), key(b)));

        // Pass 3: visit those chunks best first into the heap.
        self.len = 0;
        for p in 0..kk {
            let c = self.order.get(p).map_or(0, |&c| usize::from(c));
            self.visit(z, c, chunk, k);
        }

        // Chunks tied with the k-th best maximum may hold equal logits at lower indices.
        if let Some(&last) = self.order.get(kk.saturating_sub(1)) {
            let last = usize::from(last);
            let tau = self
                .chunk_max
                .get(last)
                .copied()
                .unwrap_or(f32::NEG_INFINITY);
            for c in last + 1..n_chunks {
                let worst = self.worst();
                if worst.value != tau || c * chunk > worst.index as usize {
                    break;
                }
                if self.chunk_max.get(c) == Some(&tau) {
                    self.visit(z, c, chunk, k);
                }
            }
        }
        Ok(self.heap.get(..self.len).unwrap_or(&[]))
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

    fn worst(&self) -> Cand {
        self.heap.first().copied().unwrap_or(Cand {
            value: f32::NEG_INFINITY,
            index: u32::MAX,
        })
    }

    fn visit(&mut self, z: &[f32], c: usize, chunk: usize, k: usize) {
        let start = c * chunk;
        let head = Cand {
            value: self.chunk_max.get(c).copied().unwrap_or(f32::NEG_INFINITY),
            index: start as u32,
        };
        if self.len == k && !better(head, self.worst()) {
            return;
        }
        let end = (start + chunk).min(z.len());
        for (j, &value) in z.get(start..end).unwrap_or(&[]).iter().enumerate() {
            self.offer(
                Cand {
                    value,
                    index: (start + j) as u32,
                },
                k,
            );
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

/// The smallest power-of-two chunk length (at least 64) that keeps the chunk count within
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
