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
use crate::confidence::Confidence;
use crate::decode::Decoder;
use crate::error::{Error, Result, What};
use crate::grid::Grid3;
use crate::gripper::Gripper;
use crate::kernels::{Kernels, Portable};
use crate::layout::MAX_DIM;
use crate::logits::SlotLogits;
use crate::math;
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

/// A decoded action in robot units.
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// Relabels a branch-agnostic error with the branch it came from.
pub(crate) fn relabel(e: Error, what: What) -> Error {
    match e {
        Error::Length {
            expected, actual, ..
        } => Error::Length {
            what,
            expected,
            actual,
        },
        Error::NonFinite { index, .. } => Error::NonFinite { what, index },
        e => e,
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

    /// Decodes one slot's logits into an action in robot units.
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
        let t = decoder
            .decode_with(&self.trans_grid, slot.trans, scratch, kernels)
            .map_err(|e| relabel(e, What::Translation))?;
        let r = match (self.layout.rot(), &self.rot_grid) {
            (Some(_), Some(g)) => Some(
                decoder
                    .decode_with(g, slot.rot, scratch, kernels)
                    .map_err(|e| relabel(e, What::Rotation))?,
            ),
            _ => None,
        };
        self.action(t, r, slot.grip)
    }

    /// The action in robot units from the decoded translation and rotation points (normalized
    /// units) and the gripper logits.
    pub(crate) fn action(&self, t: [f32; 3], r: Option<[f32; 3]>, grip: &[f32]) -> Result<Action> {
        let mut values = [0.0; MAX_DIM];
        let mut put = |dims: [usize; 3], p: [f32; 3]| {
            for (&d, v) in dims.iter().zip(p) {
                if let (Some(x), Some(n)) = (values.get_mut(d), self.norm.get(d)) {
                    *x = n.denormalize(v);
                }
            }
        };
        put(self.layout.trans(), t);
        if let (Some(dims), Some(r)) = (self.layout.rot(), r) {
            put(dims, r);
        }
        let gripper = match self.layout.grip() {
            Some(g) => {
                if grip.len() != self.grip_bins() {
                    return Err(Error::Length {
                        what: What::Gripper,
                        expected: self.grip_bins(),
                        actual: grip.len(),
                    });
                }
                let r = self.gripper.read(grip)?;
                if let Some(x) = values.get_mut(g) {
                    *x = r.value;
                }
                Some(r)
            }
            None => None,
        };
        Ok(Action {
            values,
            dim: self.layout.dim() as u8,
            gripper,
        })
    }

    /// The confidence of one slot's heatmaps under `decoder` (see [`Decoder::confidence`]).
    pub fn slot_confidence<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
    ) -> Result<SlotConfidence> {
        let trans = decoder
            .confidence(&self.trans_grid, slot.trans, scratch)
            .map_err(|e| relabel(e, What::Translation))?;
        let rot = match &self.rot_grid {
            Some(g) => Some(
                decoder
                    .confidence(g, slot.rot, scratch)
                    .map_err(|e| relabel(e, What::Rotation))?,
            ),
            None => None,
        };
        Ok(SlotConfidence { trans, rot })
    }
}
