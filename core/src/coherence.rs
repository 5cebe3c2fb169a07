//! Temporal coherence: one mode per slot chosen jointly over a chunk, and across chunks.
//!
//! A chunk's slots are successive actions, so their heatmaps share modes: decoding each slot on
//! its own can pick the left detour for one step and the right one for the next. The chain
//! decoder (`chain:K:R:S:T`) finds every slot's [`Modes`] ([`crate::mode`]) and chooses the
//! sequence `m_0 .. m_{T-1}` minimizing
//!
//! `sum_t -ln share_t(m_t) + sum_{t >= 1} |p_t(m_t) - p_{t-1}(m_{t-1})|^2 / (2 S^2)`
//!
//! (a Viterbi pass, `O(T * MAX_MODES^2)`): a slot leaves its strongest mode only for one that
//! stays within a few `S` of its neighbours' (normalized units, wrapped on periodic axes). With
//! `:carry`, an [`Anchor`] (the action being executed when the chunk's observation was taken,
//! which the server or the controller knows) stands before slot 0 with the same jump cost: a
//! new chunk switches modes mid-motion only when its evidence outweighs the jump. With
//! `:ensemble` the caller also sums the log-probabilities of the time steps that successive
//! chunks both predict ([`product_of_experts`], [`ensemble_chunk`]) before decoding: a product
//! of experts that only a distributional head allows.
//!
//! ```
//! use actionmap_core::coherence::{choose, ChainParams};
//! use actionmap_core::mode::ModeParams;
//! use actionmap_core::{Axis, Grid3, TopK};
//! // Three slots, two modes each at x = -0.6 and x = +0.6; slot 1 slightly prefers +0.6.
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 21)?, [21, 1, 1])?;
//! let params = ModeParams { k: 8, radius: 0.3, temperature: 1.0, exp: Default::default() };
//! let mut top = TopK::<64, 64>::new();
//! let mut slots = Vec::new();
//! for (left, right) in [(5.0, 4.0), (4.9, 5.0), (5.0, 4.0)] {
//!     let mut z = [-10.0f32; 21];
//!     (z[4], z[16]) = (left, right);
//!     slots.push(params.modes(&grid, &z, &mut top)?);
//! }
//! let mut picked = [0u8; 3];
//! choose(&grid, &slots, 0.2, None, &mut picked)?;
//! let x: Vec<f32> = (0..3).map(|t| slots[t].as_slice()[picked[t] as usize].point[0]).collect();
//! assert!(x.iter().all(|&x| (x + 0.6).abs() < 0.01)); // slot 1 follows its neighbours
//! # let _ = ChainParams::default();
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, What};
use crate::grid::Grid3;
use crate::gripper::Gripper;
use crate::math::{self, Exp};
use crate::mode::{distance2, ModeParams, Modes, MAX_MODES};

/// Longest chunk the chain decodes (the controller's longest chunk too).
pub const MAX_SLOTS: usize = 32;

/// What a chain takes from the chunk before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Carry {
    /// Nothing: each chunk on its own.
    #[default]
    Off,
    /// The executed action's mode is preferred ([`Anchor`]).
    Mode,
    /// As [`Carry::Mode`], and the overlapping steps' heatmaps are multiplied
    /// ([`ensemble_chunk`]).
    Ensemble,
}

/// The chain decoder's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChainParams {
    /// How each slot's modes are found.
    pub modes: ModeParams,
    /// `S`: the jump between successive slots' points that costs as much as a factor `e^(1/2)`
    /// of share, normalized units.
    pub smooth: f32,
    /// What is taken from the previous chunk.
    pub carry: Carry,
}

impl Default for ChainParams {
    fn default() -> Self {
        ChainParams {
            modes: ModeParams {
                k: 64,
                radius: 0.3,
                temperature: 1.0,
                exp: Exp::Exact,
            },
            smooth: 0.2,
            carry: Carry::Off,
        }
    }
}

impl ChainParams {
    /// Checks the mode search and a finite positive `smooth`.
    pub fn validate(&self) -> Result<()> {
        self.modes.validate()?;
        if self.smooth.is_finite() && self.smooth > 0.0 {
            Ok(())
        } else {
            Err(Error::InvalidParameter {
                name: "smooth",
                value: self.smooth,
            })
        }
    }
}

/// The action being executed when a chunk's observation was taken, normalized onto the grids:
/// the point a chain with `:carry` prefers for its slot 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Translation, normalized units.
    pub trans: [f32; 3],
    /// Rotation, normalized units, when the head has rotation.
    pub rot: Option<[f32; 3]>,
}

/// One slot's modes per branch and its gripper readout: one bounded unit of a chain's work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotModes {
    /// Translation modes.
    pub trans: Modes,
    /// Rotation modes, when the head has rotation.
    pub rot: Option<Modes>,
    /// The gripper readout, when the head has a gripper.
    pub gripper: Option<Gripper>,
}

/// A chunk's slot modes, filled one slot at a time, then chosen by [`ChunkModes::choose`].
#[derive(Debug, Clone, Default)]
pub struct ChunkModes {
    slots: heapless::Vec<SlotModes, MAX_SLOTS>,
}

/// The mode chosen per slot and branch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Choice {
    /// Index into each slot's translation modes.
    pub trans: [u8; MAX_SLOTS],
    /// Index into each slot's rotation modes (zeros without rotation).
    pub rot: [u8; MAX_SLOTS],
}

impl ChunkModes {
    /// No slots yet.
    pub const fn new() -> Self {
        ChunkModes {
            slots: heapless::Vec::new(),
        }
    }

    /// Forgets every slot.
    pub fn clear(&mut self) {
        self.slots.clear();
    }

    /// Appends the next slot; past [`MAX_SLOTS`] an error.
    pub fn push(&mut self, slot: SlotModes) -> Result<()> {
        self.slots.push(slot).map_err(|_| Error::TooLarge {
            what: "chunk slots of a chain",
            value: MAX_SLOTS + 1,
            limit: MAX_SLOTS,
        })
    }

    /// The slots so far.
    pub fn slots(&self) -> &[SlotModes] {
        &self.slots
    }

    /// The chain's choice per branch: `anchor` (used only with a carry) before slot 0.
    pub fn choose(
        &self,
        trans: &Grid3,
        rot: Option<&Grid3>,
        params: &ChainParams,
        anchor: Option<&Anchor>,
    ) -> Result<Choice> {
        let anchor = anchor.filter(|_| params.carry != Carry::Off);
        let mut choice = Choice::default();
        let mut modes = [Modes::EMPTY; MAX_SLOTS];
        let n = self.slots.len();
        for (m, s) in modes.iter_mut().zip(&self.slots) {
            *m = s.trans;
        }
        let out = choice.trans.get_mut(..n).unwrap_or(&mut []);
        choose(
            trans,
            modes.get(..n).unwrap_or(&[]),
            params.smooth,
            anchor.map(|a| a.trans),
            out,
        )?;
        if let Some(g) = rot {
            for (m, s) in modes.iter_mut().zip(&self.slots) {
                *m = s.rot.unwrap_or(Modes::EMPTY);
            }
            let out = choice.rot.get_mut(..n).unwrap_or(&mut []);
            choose(
                g,
                modes.get(..n).unwrap_or(&[]),
                params.smooth,
                anchor.and_then(|a| a.rot),
                out,
            )?;
        }
        Ok(choice)
    }
}

/// Fills `out` (one entry per slot) with the mode sequence of least cost (see the module
/// documentation); ties go to the lower mode index. An error when a slot has no mode or `out`
/// has another length.
pub fn choose(
    grid: &Grid3,
    slots: &[Modes],
    smooth: f32,
    anchor: Option<[f32; 3]>,
    out: &mut [u8],
) -> Result<()> {
    if out.len() != slots.len() || slots.len() > MAX_SLOTS {
        return Err(Error::Length {
            what: What::Output,
            expected: slots.len().min(MAX_SLOTS),
            actual: out.len(),
        });
    }
    if let Some(t) = slots.iter().position(|m| m.as_slice().is_empty()) {
        return Err(Error::Length {
            what: What::Logits,
            expected: 1,
            actual: t,
        });
    }
    // A subnormal S squares to 0; its reciprocal is then capped rather than inf, so that a
    // zero jump costs 0, never 0 * inf.
    let inv = (0.5 / (smooth * smooth)).min(f32::MAX);
    let jump = |a: [f32; 3], b: [f32; 3]| {
        let d2 = distance2(grid, a, b);
        if d2 > 0.0 {
            d2 * inv
        } else {
            0.0
        }
    };
    let mut back = [[0u8; MAX_MODES]; MAX_SLOTS];
    let mut cost = [f32::INFINITY; MAX_MODES];
    let mut prev: &[crate::mode::Mode] = &[];
    for (t, slot) in slots.iter().enumerate() {
        let mut next = [f32::INFINITY; MAX_MODES];
        for (j, m) in slot.as_slice().iter().enumerate() {
            let own = -m.log_share;
            let (best, from) = if t == 0 {
                (anchor.map_or(0.0, |a| jump(m.point, a)), 0)
            } else {
                let mut best = (f32::INFINITY, 0u8);
                for (i, p) in prev.iter().enumerate() {
                    let c = cost.get(i).copied().unwrap_or(f32::INFINITY) + jump(m.point, p.point);
                    if c < best.0 || i == 0 {
                        best = (c, i as u8);
                    }
                }
                best
            };
            if let Some(x) = next.get_mut(j) {
                *x = own + best;
            }
            if let Some(b) = back.get_mut(t).and_then(|b| b.get_mut(j)) {
                *b = from;
            }
        }
        cost = next;
        prev = slot.as_slice();
    }
    let mut at = 0u8;
    for (j, &c) in cost.iter().enumerate().take(prev.len()) {
        if c < cost.get(usize::from(at)).copied().unwrap_or(f32::INFINITY) {
            at = j as u8;
        }
    }
    for t in (0..slots.len()).rev() {
        if let Some(o) = out.get_mut(t) {
            *o = at;
        }
        at = back
            .get(t)
            .and_then(|b| b.get(usize::from(at)))
            .copied()
            .unwrap_or(0);
    }
    Ok(())
}

/// `new <- log_softmax(new) + log_softmax(prev)`: the log of the product of the two
/// distributions, unnormalized (a softmax of it is their normalized product). Both must be
/// finite and of one length; the result is finite (clamped at `-f32::MAX`).
pub fn product_of_experts(prev: &[f32], new: &mut [f32], exp: Exp) -> Result<()> {
    if prev.len() != new.len() {
        return Err(Error::Length {
            what: What::Logits,
            expected: new.len(),
            actual: prev.len(),
        });
    }
    math::check_finite(prev, What::Logits)?;
    math::check_finite(new, What::Logits)?;
    let (lp, ln) = (math::log_sum_exp(prev, exp), math::log_sum_exp(new, exp));
    for (n, &p) in new.iter_mut().zip(prev) {
        *n = ((*n - ln) + (p - lp)).max(-f32::MAX);
    }
    Ok(())
}

/// The gripper's product of experts: one logit is a log-odds, so two add; two bins are a
/// distribution, as for the heatmaps.
fn gripper_product(prev: &[f32], new: &mut [f32], exp: Exp) -> Result<()> {
    match (prev, &mut *new) {
        ([p], [n]) => {
            math::check_finite(&[*p, *n], What::Gripper)?;
            *n = (*n + *p).clamp(-f32::MAX, f32::MAX);
            Ok(())
        }
        _ => product_of_experts(prev, new, exp),
    }
}

/// Multiplies the new chunk's slot `t` by the previous chunk's slot `t + offset` (the same
/// future time step) for every slot both predict, per branch, in place: `prev` and `new` are
/// `[slots * bins]` per branch (translation, rotation, gripper), as in
/// [`crate::logits::LogitsMut`].
pub fn ensemble_chunk(
    bins: [usize; 3],
    prev: [&[f32]; 3],
    new: [&mut [f32]; 3],
    offset: usize,
    exp: Exp,
) -> Result<()> {
    for (b, ((&n, p), q)) in bins.iter().zip(prev).zip(new).enumerate() {
        if n == 0 {
            continue;
        }
        let past = p.chunks_exact(n).skip(offset);
        for (old, cur) in past.zip(q.chunks_exact_mut(n)) {
            if b == 2 {
                gripper_product(old, cur, exp)?;
            } else {
                product_of_experts(old, cur, exp)?;
            }
        }
    }
    Ok(())
}
