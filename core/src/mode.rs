//! Modes of a heatmap, and the mode-seeking decoder.
//!
//! When the demonstrations hold several valid actions the heatmap has several blobs, and top-k
//! soft-argmax averages them: with two equal peaks the top 10 bins straddle both and the decoded
//! point lies between them, the one action that is wrong for both. Here the `k` largest logits
//! are clustered instead: taken best first (larger logit, then lower index), each joins the
//! nearest cluster whose peak is within `radius` (normalized units, wrapped on periodic axes) or
//! is its grid neighbour, or starts a new one, up to [`MAX_MODES`]; a bin beyond that capacity
//! and every cluster's reach still counts in the total weight but joins none. (Neighbours always
//! join: a blob centered between two bins has two equal peaks, which a radius below the bin
//! step would split into two modes of one blob.) A cluster is a [`Mode`]: the softmax-weighted
//! mean of its bins (at the decoder's temperature, the top-k decoder's weights), its share of the
//! top-k weight, its peak. The mode-seeking decoder (`mode:K:R:T`) returns the point of the mode
//! of largest share; [`crate::coherence`] chains modes over a chunk.
//!
//! Guarantees, each tested: the modes do not depend on the order the candidates come in (they
//! are sorted first); every bin of a mode is within `reach = max(radius, neighbour_reach)` of its
//! peak, so a decoded point is never further than `reach` from the peak of the mode it came from
//! and two blobs further than `2 * reach` apart are never mixed; with one cluster (a single blob
//! within `radius`) the point is the top-k soft-argmax's; the cost is a top-k selection plus
//! `O(k log k + k * MAX_MODES)` whatever the ordering of the logits.
//!
//! ```
//! use actionmap_core::{Axis, Decoder, Grid3, TopK};
//! // Two equal blobs at x = -0.6 and x = +0.6 on a 1-D grid.
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 21)?, [21, 1, 1])?;
//! let mut z = [-10.0f32; 21];
//! for (i, v) in [(3, 4.0), (4, 5.0), (5, 4.0), (15, 4.0), (16, 5.0), (17, 4.0)] {
//!     z[i] = v;
//! }
//! let mut top = TopK::<64, 64>::new();
//! let averaged = "topk:10:1.0".parse::<Decoder>()?.decode(&grid, &z, &mut top)?;
//! let mode = "mode:10:0.3:1.0".parse::<Decoder>()?.decode(&grid, &z, &mut top)?;
//! assert!(averaged[0].abs() < 0.05); // between the blobs
//! assert!((mode[0] + 0.6).abs() < 0.05); // of two equal modes, the one with the better peak
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::Grid3;
use crate::math::Exp;
use crate::mean::WeightedMean;
use crate::topk::{rank, Cand, TopK};

/// Most modes kept per heatmap.
pub const MAX_MODES: usize = 8;

/// One mode of a heatmap: a cluster of its top-k bins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Softmax-weighted mean of the cluster's bins, normalized units (circular on periodic axes).
    pub point: [f32; 3],
    /// Flat index of the cluster's largest logit.
    pub peak: u32,
    /// `ln` of the cluster's share of the top-k weight at the decoder's temperature (`<= 0`).
    pub log_share: f32,
    /// `sum e^(z - z_max)` over the cluster's bins (temperature 1), for its softmax mass.
    pub mass: f32,
    /// Top-k bins in the cluster.
    pub bins: u16,
}

const NO_MODE: Mode = Mode {
    point: [0.0; 3],
    peak: 0,
    log_share: f32::NEG_INFINITY,
    mass: 0.0,
    bins: 0,
};

/// The modes of one heatmap, largest share first (ties: the better peak first).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Modes {
    modes: [Mode; MAX_MODES],
    len: u8,
}

impl Default for Modes {
    fn default() -> Self {
        Modes::EMPTY
    }
}

impl Modes {
    /// No modes.
    pub const EMPTY: Modes = Modes {
        modes: [NO_MODE; MAX_MODES],
        len: 0,
    };

    /// The modes, largest share first.
    pub fn as_slice(&self) -> &[Mode] {
        self.modes.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// The mode of largest share (`None` only for [`Modes::EMPTY`]).
    pub fn strongest(&self) -> Option<&Mode> {
        self.as_slice().first()
    }
}

/// The parameters of a mode search: the top-k set, the cluster radius, the temperature.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModeParams {
    /// Number of bins clustered.
    pub k: u16,
    /// Largest distance of a bin from its cluster's peak, normalized units.
    pub radius: f32,
    /// Softmax temperature of the weights.
    pub temperature: f32,
    /// Exponential used for the weights.
    pub exp: Exp,
}

fn positive(name: &'static str, value: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidParameter { name, value })
    }
}

impl ModeParams {
    /// Checks k >= 1 and a finite positive radius and temperature.
    pub fn validate(&self) -> Result<()> {
        if self.k == 0 {
            return Err(Error::InvalidParameter {
                name: "k",
                value: 0.0,
            });
        }
        positive("radius", self.radius)?;
        positive("temperature", self.temperature)
    }

    /// The modes of logits `z` over `grid` (length and finiteness checked by the selection).
    pub fn modes<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<Modes> {
        self.validate()?;
        crate::decode::check_len(grid, z)?;
        scratch.select(z, usize::from(self.k).min(z.len()))?;
        Ok(self.cluster(grid, scratch.selected_mut()))
    }

    /// Clusters candidate bins of `grid` given in any order (they are sorted in place first, so
    /// the result does not depend on that order).
    pub fn cluster(&self, grid: &Grid3, cands: &mut [Cand]) -> Modes {
        cands.sort_unstable_by(|&a, &b| rank(a, b));
        let top = cands.first().map_or(0.0, |c| c.value);
        let r2 = self.radius * self.radius;
        let mut seeds = [[0.0f32; 3]; MAX_MODES];
        let mut acc = [Cluster::new(grid); MAX_MODES];
        let (mut n, mut total) = (0usize, 0.0f32);
        for c in cands.iter() {
            let w = self.exp.exp((c.value - top) / self.temperature);
            total += w;
            let Some(p) = grid.center(c.index as usize) else {
                continue;
            };
            let mut nearest: Option<(usize, f32)> = None;
            for (i, (s, a)) in seeds.iter().zip(&acc).take(n).enumerate() {
                let d2 = distance2(grid, p, *s);
                let near = d2 <= r2 || adjacent(grid, a.peak, c.index);
                if near && nearest.is_none_or(|(_, best)| d2 < best) {
                    nearest = Some((i, d2));
                }
            }
            let i = match nearest {
                Some((i, _)) => i,
                None if n < MAX_MODES => {
                    if let (Some(s), Some(a)) = (seeds.get_mut(n), acc.get_mut(n)) {
                        *s = p;
                        a.peak = c.index;
                    }
                    n += 1;
                    n - 1
                }
                None => continue,
            };
            if let Some(a) = acc.get_mut(i) {
                a.mean.add_voxel(c.index as usize, w);
                a.mass += self.exp.exp(c.value - top);
                a.bins = a.bins.saturating_add(1);
            }
        }
        let mut out = Modes::EMPTY;
        for (slot, (a, seed)) in out.modes.iter_mut().zip(acc.iter().zip(&seeds)).take(n) {
            let w = a.mean.total();
            *slot = Mode {
                // A cluster whose weights all underflowed has no mean: its peak stands for it.
                point: if w > 0.0 { a.mean.finish() } else { *seed },
                peak: a.peak,
                log_share: libm::logf(w / total),
                mass: a.mass,
                bins: a.bins,
            };
        }
        out.len = n as u8;
        // Largest share first; a stable insertion sort keeps equal shares in peak order.
        let modes = out.modes.get_mut(..n).unwrap_or(&mut []);
        for i in 1..modes.len() {
            let mut j = i;
            while j > 0 {
                let (Some(a), Some(b)) = (modes.get(j - 1), modes.get(j)) else {
                    break;
                };
                if b.log_share <= a.log_share {
                    break;
                }
                modes.swap(j - 1, j);
                j -= 1;
            }
        }
        out
    }
}

/// One cluster being accumulated.
#[derive(Debug, Clone, Copy)]
struct Cluster<'g> {
    mean: WeightedMean<'g>,
    mass: f32,
    peak: u32,
    bins: u16,
}

impl<'g> Cluster<'g> {
    fn new(grid: &'g Grid3) -> Self {
        Cluster {
            mean: WeightedMean::new(grid),
            mass: 0.0,
            peak: 0,
            bins: 0,
        }
    }
}

/// Whether flat bins `a` and `b` of `grid` are neighbours: at most one bin apart on every axis.
fn adjacent(grid: &Grid3, a: u32, b: u32) -> bool {
    match (grid.unravel(a as usize), grid.unravel(b as usize)) {
        (Some(i), Some(j)) => i.iter().zip(&j).all(|(x, y)| x.abs_diff(*y) <= 1),
        _ => false,
    }
}

/// The distance from a bin's center to its farthest neighbour's: one step on every axis.
pub fn neighbour_reach(grid: &Grid3) -> f32 {
    crate::math::sqrt(distance2(grid, [0.0; 3], grid.axes().map(|a| a.step())))
}

/// Squared distance between two points of `grid`, wrapped on periodic axes (`inf` when it
/// overflows, never NaN for finite points).
pub fn distance2(grid: &Grid3, a: [f32; 3], b: [f32; 3]) -> f32 {
    grid.axes()
        .iter()
        .zip(a.iter().zip(&b))
        .map(|(axis, (&x, &y))| {
            let d = axis.distance(x, y);
            d * d
        })
        .sum()
}
