//! From an action to its training targets, and from a slot's outputs back to an action.
//!
//! [`HeadSpec::normalize`] maps robot units onto the grids (clamped into them),
//! [`HeadSpec::target`] gives a slot's Gaussian blobs and gripper label,
//! [`HeadSpec::decode_action`] turns one slot's logits into an action in robot units,
//! [`HeadSpec::slot_confidence`] says how peaked its heatmaps are, and
//! [`HeadSpec::decode_regression`] reads an L1 head's output.
//!
//! ```
//! use actionmap_core::{ChunkLogits, HeadSpec, TopK};
//! let spec = HeadSpec::example()?;
//! let mut frame = vec![0.0f32; ChunkLogits::frame_len(&spec, 1)];
//! let peak = spec.trans_grid.nearest([0.5, 0.0, -0.5]);
//! frame[peak] = 20.0;
//! let slot = ChunkLogits::from_frame(&spec, &frame, 1)?.slot(0).unwrap();
//! let mut top = TopK::<64, 64>::new();
//! let a = spec.decode_action(&spec.decoder, slot, &mut top)?;
//! assert!((a.as_slice()[0] - 0.5).abs() < 0.2 && (a.as_slice()[2] + 0.5).abs() < 0.3);
//! assert!(spec.slot_confidence(&spec.decoder, slot, &mut top)?.peak_mass() > 0.9);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use super::HeadSpec;
use crate::coherence::{Anchor, ChainParams, ChunkModes, SlotModes};
use crate::confidence::Confidence;
use crate::decode::Decoder;
use crate::error::{Error, Result, What};
use crate::grid::Grid3;
use crate::gripper::Gripper;
use crate::kernels::{Kernels, Portable};
use crate::layout::MAX_DIM;
use crate::logits::{ChunkLogits, SlotLogits};
use crate::math;
use crate::mode::ModeParams;
use crate::target::Blob;
use crate::topk::TopK;

/// The targets of one chunk slot.
#[derive(Debug, Clone)]
pub struct SlotTarget {
    /// Translation blob.
    pub trans: Blob,
    /// Rotation blob, when the head has rotation.
    pub rot: Option<Blob>,
    /// Gripper label ("closed"), when the head has a gripper.
    pub grip: Option<bool>,
}

/// A decoded action in robot units (the default is an empty placeholder, zero values).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Action {
    values: [f32; MAX_DIM],
    dim: u8,
    /// The gripper readout, when the head has a gripper.
    pub gripper: Option<Gripper>,
}

impl Action {
    /// The action vector, in layout order.
    pub fn as_slice(&self) -> &[f32] {
        self.values.get(..usize::from(self.dim)).unwrap_or(&[])
    }
}

/// How peaked one slot's heatmaps are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotConfidence {
    /// The translation heatmap's.
    pub trans: Confidence,
    /// The rotation heatmap's, when the head has rotation.
    pub rot: Option<Confidence>,
}

impl SlotConfidence {
    /// The smaller peak mass of the two heatmaps (what a confidence gate compares).
    pub fn peak_mass(&self) -> f32 {
        self.rot.map_or(self.trans.peak_mass, |r| {
            r.peak_mass.min(self.trans.peak_mass)
        })
    }
}

impl HeadSpec {
    /// A robot-unit action normalized for the grids (translation and rotation clamped into
    /// their grids; the gripper passed through).
    pub fn normalize(&self, action: &[f32]) -> Result<[f32; MAX_DIM]> {
        let dim = self.layout.dim();
        if action.len() != dim {
            return Err(Error::Length {
                what: What::Action,
                expected: dim,
                actual: action.len(),
            });
        }
        if let Some(index) = action.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        let mut u = [0.0; MAX_DIM];
        for ((u, &a), n) in u.iter_mut().zip(action).zip(&self.norm) {
            *u = n.normalize(a);
        }
        let mut clamp = |dims: [usize; 3], grid: &Grid3| {
            let p = grid.clamp(dims.map(|d| u.get(d).copied().unwrap_or(0.0)));
            for (d, v) in dims.iter().zip(p) {
                if let Some(x) = u.get_mut(*d) {
                    *x = v;
                }
            }
        };
        clamp(self.layout.trans(), &self.trans_grid);
        if let (Some(dims), Some(g)) = (self.layout.rot(), &self.rot_grid) {
            clamp(dims, g);
        }
        if let Some(g) = self.layout.grip() {
            if let (Some(x), Some(&a)) = (u.get_mut(g), action.get(g)) {
                *x = a;
            }
        }
        // A finite value far beyond the stats normalizes to +-inf, which a periodic grid cannot
        // wrap (NaN); refuse it rather than return NaN.
        if let Some(index) = u.iter().take(dim).position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        Ok(u)
    }

    /// The training targets of one robot-unit action.
    pub fn target(&self, action: &[f32]) -> Result<SlotTarget> {
        let u = self.normalize(action)?;
        let pick = |dims: [usize; 3]| dims.map(|d| u.get(d).copied().unwrap_or(0.0));
        let trans = Blob::new(
            &self.trans_grid,
            pick(self.layout.trans()),
            self.sigma_trans,
        )?;
        let rot = match (self.layout.rot(), &self.rot_grid) {
            (Some(dims), Some(g)) => Some(Blob::new(g, pick(dims), self.sigma_rot)?),
            _ => None,
        };
        let grip = self
            .layout
            .grip()
            .and_then(|g| action.get(g))
            .map(|&a| self.gripper.label(a));
        Ok(SlotTarget { trans, rot, grip })
    }

    /// Decodes one slot of a regression head's output (normalized actions, the gripper raw)
    /// into an action in robot units; the gripper is thresholded at the midpoint of the map.
    pub fn decode_regression(&self, out: &[f32]) -> Result<Action> {
        let dim = self.layout.dim();
        if out.len() != dim {
            return Err(Error::Length {
                what: What::Output,
                expected: dim,
                actual: out.len(),
            });
        }
        math::check_finite(out, What::Output)?;
        let mut values = [0.0; MAX_DIM];
        for ((v, &u), n) in values.iter_mut().zip(out).zip(&self.norm) {
            *v = n.denormalize(u);
        }
        // A huge but finite output overflows in robot units: refused, never returned as inf.
        let grip = self.layout.grip();
        if let Some(index) = (0..dim)
            .filter(|&i| Some(i) != grip)
            .find(|&i| values.get(i).is_some_and(|v| !v.is_finite()))
        {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        let gripper = self.layout.grip().and_then(|g| out.get(g)).map(|&raw| {
            let closed = self.gripper.label(raw);
            let p_close = ((raw - self.gripper.open) / (self.gripper.close - self.gripper.open))
                .clamp(0.0, 1.0);
            Gripper {
                value: if closed {
                    self.gripper.close
                } else {
                    self.gripper.open
                },
                p_close,
                closed,
            }
        });
        if let (Some(g), Some(r)) = (self.layout.grip(), gripper) {
            if let Some(x) = values.get_mut(g) {
                *x = r.value;
            }
        }
        Ok(Action {
            values,
            dim: self.layout.dim() as u8,
            gripper,
        })
    }

    /// Decodes one slot's logits into an action in robot units (a chain decoder, which needs
    /// the whole chunk, decodes a slot on its own as the mode-seeking decoder does).
    pub fn decode_action<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
    ) -> Result<Action> {
        self.decode_action_with(decoder, slot, scratch, &Portable)
    }

    /// [`HeadSpec::decode_action`] with `kernels` for the top-k selection's pass (the same
    /// action).
    pub fn decode_action_with<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
        kernels: &impl Kernels,
    ) -> Result<Action> {
        let (t, r) = self.branches(slot, |g, z| decoder.decode_with(g, z, scratch, kernels))?;
        let gripper = self.read_gripper(slot.grip)?;
        Ok(self.assemble(t, r, gripper))
    }

    /// One slot's modes per branch and its gripper readout (a chain's unit of work).
    pub fn slot_modes<const K: usize, const M: usize>(
        &self,
        params: &ModeParams,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
    ) -> Result<SlotModes> {
        let (trans, rot) = self.branches(slot, |g, z| params.modes(g, z, scratch))?;
        let gripper = self.read_gripper(slot.grip)?;
        Ok(SlotModes {
            trans,
            rot,
            gripper,
        })
    }

    /// The actions of a chain's choice over `modes`, one per slot, into `out`; returns how
    /// many. `anchor` (see [`Anchor`]) counts only for a chain with a carry.
    pub fn chain_actions<'o>(
        &self,
        params: &ChainParams,
        modes: &ChunkModes,
        anchor: Option<&Anchor>,
        out: &'o mut [Action],
    ) -> Result<&'o [Action]> {
        let n = modes.slots().len();
        if out.len() < n {
            return Err(Error::Length {
                what: What::Output,
                expected: n,
                actual: out.len(),
            });
        }
        let choice = modes.choose(&self.trans_grid, self.rot_grid.as_ref(), params, anchor)?;
        let pick = |m: &crate::mode::Modes, i: u8| {
            m.as_slice()
                .get(usize::from(i))
                .or(m.strongest())
                .map(|m| m.point)
        };
        for (t, (s, o)) in modes.slots().iter().zip(out.iter_mut()).enumerate() {
            let at = |c: &[u8; crate::coherence::MAX_SLOTS]| c.get(t).copied().unwrap_or(0);
            let trans = pick(&s.trans, at(&choice.trans)).ok_or(Error::Length {
                what: What::Translation,
                expected: 1,
                actual: 0,
            })?;
            let rot = s.rot.as_ref().and_then(|r| pick(r, at(&choice.rot)));
            *o = self.assemble(trans, rot, s.gripper);
        }
        Ok(out.get(..n).unwrap_or(&[]))
    }

    /// Decodes a whole chunk into `out` (one action per slot; returns them). A chain decoder
    /// chooses its modes jointly over the slots, with `anchor` before slot 0 when it carries;
    /// every other decoder decodes each slot on its own and ignores `anchor`.
    pub fn decode_chunk<'o, const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        chunk: &ChunkLogits<'_>,
        anchor: Option<&Anchor>,
        scratch: &mut TopK<K, M>,
        out: &'o mut [Action],
    ) -> Result<&'o [Action]> {
        let n = chunk.slots();
        if out.len() < n {
            return Err(Error::Length {
                what: What::Output,
                expected: n,
                actual: out.len(),
            });
        }
        match decoder {
            Decoder::Chain(params) => {
                decoder.validate()?;
                let mut modes = ChunkModes::new();
                for slot in chunk.iter() {
                    modes.push(self.slot_modes(&params.modes, slot, scratch)?)?;
                }
                self.chain_actions(params, &modes, anchor, out)
            }
            _ => {
                for (slot, o) in chunk.iter().zip(out.iter_mut()) {
                    *o = self.decode_action(decoder, slot, scratch)?;
                }
                Ok(out.get(..n).unwrap_or(&[]))
            }
        }
    }

    /// The [`Anchor`] of an action in robot units (`layout.dim()` values): it normalized onto
    /// the grids.
    pub fn anchor(&self, action: &[f32]) -> Result<Anchor> {
        let u = self.normalize(action)?;
        let pick = |dims: [usize; 3]| dims.map(|d| u.get(d).copied().unwrap_or(0.0));
        Ok(Anchor {
            trans: pick(self.layout.trans()),
            rot: self.layout.rot().map(pick),
        })
    }

    /// The grid of rotation branch logits are decoded on: the head's rotation grid when its
    /// layout has rotation dimensions ([`HeadSpec::decode_action`] decodes them), else `None`.
    pub fn decoded_rot_grid(&self) -> Option<&Grid3> {
        self.rot_grid
            .as_ref()
            .filter(|_| self.layout.rot().is_some())
    }

    /// `f` on the translation heatmap and, when the head has rotation, on the rotation one;
    /// their errors name the branch.
    pub(crate) fn branches<T>(
        &self,
        slot: SlotLogits<'_>,
        mut f: impl FnMut(&Grid3, &[f32]) -> Result<T>,
    ) -> Result<(T, Option<T>)> {
        let t = f(&self.trans_grid, slot.trans).map_err(|e| e.in_branch(What::Translation))?;
        let r = match self.decoded_rot_grid() {
            Some(g) => Some(f(g, slot.rot).map_err(|e| e.in_branch(What::Rotation))?),
            None => None,
        };
        Ok((t, r))
    }

    /// The gripper readout of a slot, when the head has a gripper.
    pub fn read_gripper(&self, grip: &[f32]) -> Result<Option<Gripper>> {
        if self.layout.grip().is_none() {
            return Ok(None);
        }
        if grip.len() != self.grip_bins() {
            return Err(Error::Length {
                what: What::Gripper,
                expected: self.grip_bins(),
                actual: grip.len(),
            });
        }
        self.gripper.read(grip).map(Some)
    }

    /// An action in robot units from its normalized translation and rotation points and its
    /// gripper readout.
    pub fn assemble(
        &self,
        trans: [f32; 3],
        rot: Option<[f32; 3]>,
        gripper: Option<Gripper>,
    ) -> Action {
        let mut values = [0.0; MAX_DIM];
        let mut put = |dims: [usize; 3], p: [f32; 3]| {
            for (&d, v) in dims.iter().zip(p) {
                if let (Some(x), Some(n)) = (values.get_mut(d), self.norm.get(d)) {
                    *x = n.denormalize(v);
                }
            }
        };
        put(self.layout.trans(), trans);
        if let (Some(dims), Some(r)) = (self.layout.rot(), rot) {
            put(dims, r);
        }
        if let (Some(g), Some(r)) = (self.layout.grip(), gripper) {
            if let Some(x) = values.get_mut(g) {
                *x = r.value;
            }
        }
        Action {
            values,
            dim: self.layout.dim() as u8,
            gripper,
        }
    }

    /// The confidence of one slot's heatmaps under `decoder` (see [`Decoder::confidence`]).
    pub fn slot_confidence<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
    ) -> Result<SlotConfidence> {
        let (trans, rot) = self.branches(slot, |g, z| decoder.confidence(g, z, scratch))?;
        Ok(SlotConfidence { trans, rot })
    }
}
