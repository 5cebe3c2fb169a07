//! How sure a branch is of its decoded point: [`Confidence`], for a controller's safety monitor.
//!
//! Its peak mass and entropy need the softmax's normalizer, a pass over every bin.
//! [`Decoder::confidence`] makes that pass at once; [`Decoder::confidence_pass`] returns a
//! [`ConfidencePass`] that a control loop advances a bounded number of bins per tick, with the
//! same result to the bit.
//!
//! ```
//! use actionmap_core::{Axis, Decoder, Grid3, TopK};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 8)?, [8, 8, 8])?;
//! let mut z = [0.0f32; 512];
//! z[100] = 12.0;
//! let (d, mut top) = (Decoder::default(), TopK::<64, 64>::new());
//! let whole = d.confidence(&grid, &z, &mut top)?;
//! let mut pass = d.confidence_pass(&grid, &z)?;
//! while !pass.advance(&z, 256) {}
//! assert_eq!(pass.finish(&grid, &z, &mut top)?, whole);
//! assert!(whole.peak_mass > 0.8 && whole.entropy < 0.2);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::coherence::ChainParams;
use crate::decode::{check_len, Decoder};
use crate::error::{Error, Result, What};
use crate::grid::Grid3;
use crate::kernels::{self, Kernels, Portable};
use crate::math::{self, Exp, Lanes};
use crate::mode::Modes;
use crate::topk::{argmax, Cand, TopK};

/// How sure a branch is of its decoded point, for a controller's safety monitor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Confidence {
    /// Softmax (T = 1) mass of the bins the decoder used: the top-k set, the argmax bin, for
    /// full-grid soft-argmax the 3x3x3 neighbourhood of the argmax, for the mode-seeking and
    /// chain decoders the strongest mode's bins (a chain may choose another mode).
    pub peak_mass: f32,
    /// Entropy of the softmax over the whole grid divided by `ln(bins)`: 0 is one-hot, 1 uniform
    /// (NaN from a pass made [`ConfidencePass::peak_mass_only`], which does not sum it).
    pub entropy: f32,
}

pub use crate::kernels::BLOCK;

/// The full-grid sums behind a [`Confidence`], accumulated a block of bins at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfidencePass {
    decoder: Decoder,
    exp: Exp,
    max: f32,
    /// `sum e^(z - max)` so far.
    acc: Lanes,
    /// `sum e^(z - max) (z - max)` so far.
    acc_z: Lanes,
    /// Bins summed so far.
    done: usize,
    /// Whether `acc_z` is summed.
    entropy: bool,
}

impl Decoder {
    /// The decoder's [`Confidence`] for logits `z` over `grid`, in one pass.
    pub fn confidence<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<Confidence> {
        let mut pass = self.confidence_pass(grid, z)?;
        pass.advance(z, z.len());
        pass.finish(grid, z, scratch)
    }

    /// Starts a [`Confidence`] pass over `z`: checks the logits and finds their maximum (one
    /// vectorized pass); [`ConfidencePass::advance`] then sums the bins.
    pub fn confidence_pass(&self, grid: &Grid3, z: &[f32]) -> Result<ConfidencePass> {
        self.validate()?;
        check_len(grid, z)?;
        Ok(ConfidencePass::new(
            *self,
            math::max_finite(z, What::Logits)?,
        ))
    }

    /// Starts a [`Confidence`] pass over `z` after a top-k selection `sel` of it (non-empty):
    /// the selection's best logit is the maximum, and the selection proved every logit finite,
    /// so the pass needs no pass of its own before [`ConfidencePass::advance`].
    pub fn confidence_after(
        &self,
        grid: &Grid3,
        z: &[f32],
        sel: &[Cand],
    ) -> Result<ConfidencePass> {
        self.validate()?;
        check_len(grid, z)?;
        let max = sel.iter().map(|c| c.value).reduce(f32::max);
        let max = max.ok_or(Error::Length {
            what: What::Logits,
            expected: 1,
            actual: 0,
        })?;
        Ok(ConfidencePass::new(*self, max))
    }
}

impl ConfidencePass {
    /// A pass of `decoder` over logits whose maximum is `max` (checked finite by the caller).
    pub(crate) fn new(decoder: Decoder, max: f32) -> ConfidencePass {
        ConfidencePass {
            decoder,
            exp: decoder.exp(),
            max,
            acc: Lanes::default(),
            acc_z: Lanes::default(),
            done: 0,
            entropy: true,
        }
    }

    /// The same pass without the entropy's sum, for a controller's gate, which reads only the
    /// peak mass: that is the same to the bit, [`Confidence::entropy`] is NaN, and each bin
    /// costs a few operations less. Call it before [`ConfidencePass::advance`].
    pub fn peak_mass_only(self) -> ConfidencePass {
        ConfidencePass {
            entropy: false,
            ..self
        }
    }

    /// Sums at least `bins` more bins of `z`, in whole [`BLOCK`]s (at least one), so any split
    /// gives the same sums; returns whether every bin is summed. `z` must be the logits the
    /// pass started on.
    pub fn advance(&mut self, z: &[f32], bins: usize) -> bool {
        self.advance_with(z, bins, &Portable)
    }

    /// [`ConfidencePass::advance`] with `kernels` summing the fast exponentials (the same sums).
    pub fn advance_with(&mut self, z: &[f32], bins: usize, kernels: &impl Kernels) -> bool {
        let (start, m) = (self.done.min(z.len()), self.max);
        let blocks = bins.div_ceil(BLOCK).max(1);
        let end = start
            .saturating_add(blocks.saturating_mul(BLOCK))
            .min(z.len());
        let part = z.get(start..end).unwrap_or_default();
        let (acc, acc_z) = (&mut self.acc, &mut self.acc_z);
        match (self.exp, self.entropy) {
            (Exp::Exact, true) => kernels::exp_sums(part, m, libm::expf, acc, acc_z),
            (Exp::Exact, false) => kernels::exp_sum(part, m, libm::expf, acc),
            (Exp::Fast, true) => kernels.exp_fast_sums(part, m, acc, acc_z),
            (Exp::Fast, false) => kernels.exp_fast_sum(part, m, acc),
        }
        self.done = end;
        self.is_done(z)
    }

    /// Whether every bin of `z` is summed.
    pub fn is_done(&self, z: &[f32]) -> bool {
        self.done >= z.len()
    }

    /// The [`Confidence`] from the sums and the bins the decoder uses (its top-k selection, the
    /// argmax, or the argmax's neighbourhood); an error until [`ConfidencePass::advance`] has
    /// covered every bin.
    pub fn finish<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<Confidence> {
        match self.decoder {
            Decoder::TopK { k, .. } | Decoder::Mean { k } => {
                check_len(grid, z)?;
                self.check_done(z)?;
                let sel = scratch.select(z, usize::from(k).min(z.len()))?;
                Ok(self.finish_selected(z, sel))
            }
            _ => self.finish_peak(grid, z, scratch),
        }
    }

    /// The [`Confidence`] of a top-k or mean decoder whose selection of `z` is `sel` (what its
    /// decode selected; for argmax, its one best logit), once every bin is summed.
    pub fn finish_selected(&self, z: &[f32], sel: &[Cand]) -> Confidence {
        let (exp, m, ln_acc) = (self.exp, self.max, libm::logf(self.acc.total()));
        let peak_mass = sel.iter().map(|c| exp.exp(c.value - m - ln_acc)).sum();
        self.confidence(z, ln_acc, peak_mass)
    }

    /// The [`Confidence`] of an argmax, soft-argmax, mode-seeking or chain decoder.
    fn finish_peak<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<Confidence> {
        check_len(grid, z)?;
        self.check_done(z)?;
        let (exp, m, ln_acc) = (self.exp, self.max, libm::logf(self.acc.total()));
        let p = |x: f32| exp.exp(x - m - ln_acc);
        let peak_mass = match self.decoder {
            Decoder::SoftArgmax { .. } => neighbourhood_mass(grid, z, argmax(z)?, p),
            // The strongest mode's bins: `mass` sums e^(z - max) over them.
            Decoder::Mode(params) | Decoder::Chain(ChainParams { modes: params, .. }) => {
                return Ok(self.finish_modes(z, &params.modes(grid, z, scratch)?));
            }
            Decoder::TopK { .. } | Decoder::Mean { .. } | Decoder::Argmax => p(m),
        };
        Ok(self.confidence(z, ln_acc, peak_mass))
    }

    /// The [`Confidence`] of a mode-seeking or chain decoder whose modes of `z` are `modes`
    /// (what its decode found), once every bin is summed: the strongest mode's mass.
    pub fn finish_modes(&self, z: &[f32], modes: &Modes) -> Confidence {
        let ln_acc = libm::logf(self.acc.total());
        let peak_mass = modes
            .strongest()
            .map_or(0.0, |mode| mode.mass / self.acc.total());
        self.confidence(z, ln_acc, peak_mass)
    }

    /// An error until [`ConfidencePass::advance`] has covered every bin.
    fn check_done(&self, z: &[f32]) -> Result<()> {
        if self.is_done(z) {
            Ok(())
        } else {
            Err(Error::Length {
                what: What::Logits,
                expected: z.len(),
                actual: self.done,
            })
        }
    }

    /// Entropy from the sums (H = lse - E_p[z]; with zs = z - m: H = ln(acc) - acc_z / acc),
    /// beside `peak_mass`.
    fn confidence(&self, z: &[f32], ln_acc: f32, peak_mass: f32) -> Confidence {
        let entropy = if !self.entropy {
            f32::NAN
        } else if z.len() > 1 {
            (ln_acc - self.acc_z.total() / self.acc.total()) / libm::logf(z.len() as f32)
        } else {
            0.0
        };
        Confidence {
            peak_mass: peak_mass.min(1.0),
            // A NaN (not summed) stays NaN.
            entropy: entropy.clamp(0.0, 1.0),
        }
    }
}

/// Softmax mass of the 3x3x3 block around voxel `center` (clipped at the grid's faces).
fn neighbourhood_mass(grid: &Grid3, z: &[f32], center: usize, p: impl Fn(f32) -> f32) -> f32 {
    let Some(c) = grid.unravel(center) else {
        return 0.0;
    };
    let mut mass = 0.0;
    for dx in 0..3 {
        for dy in 0..3 {
            for dz in 0..3 {
                let i = [
                    (c[0] + dx).checked_sub(1),
                    (c[1] + dy).checked_sub(1),
                    (c[2] + dz).checked_sub(1),
                ];
                if let [Some(x), Some(y), Some(zz)] = i {
                    if let Some(v) = grid.ravel([x, y, zz]).and_then(|f| z.get(f)) {
                        mass += p(*v);
                    }
                }
            }
        }
    }
    mass
}
