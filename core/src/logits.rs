//! A chunk's logits: `[T, bins]` row-major per branch, and the view of one slot.
//!
//! The forward pass writes a chunk into three branch buffers ([`LogitsMut`]); a controller or a
//! network message carries them as one frame laid out `[T * nt | T * nr | T * ng]` (translation,
//! rotation, gripper). [`ChunkLogits`] reads either form and hands out one slot at a time
//! ([`SlotLogits`]), which is what [`crate::HeadSpec::decode_action`] and
//! [`crate::HeadSpec::slot_confidence`] take. The layout is defined here and nowhere else.
//!
//! ```
//! use actionmap_core::{ChunkLogits, HeadSpec};
//! let spec = HeadSpec::example()?;
//! let (t, nt) = (spec.chunk(), spec.trans_bins());
//! let mut frame = vec![0.0f32; ChunkLogits::frame_len(&spec, t)];
//! frame[nt + 3] = 5.0; // slot 1, translation bin 3
//! frame[t * nt + 1] = 2.0; // slot 1's gripper logit (no rotation in `xyz g`)
//! let chunk = ChunkLogits::from_frame(&spec, &frame, t)?;
//! let slot = chunk.slot(1).unwrap();
//! assert_eq!((slot.trans[3], slot.rot.len(), slot.grip), (5.0, 0, &[2.0][..]));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Error, Result, What};
use crate::spec::HeadSpec;

/// One chunk slot's logits: translation, rotation (empty without) and gripper (empty without).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotLogits<'a> {
    /// Translation logits, one per voxel.
    pub trans: &'a [f32],
    /// Rotation logits, one per voxel (empty without rotation).
    pub rot: &'a [f32],
    /// Gripper logits (empty without gripper).
    pub grip: &'a [f32],
}

/// Output buffers of a forward pass: `[T, bins]` row-major per branch.
#[derive(Debug)]
pub struct LogitsMut<'o> {
    /// Translation logits, `T * trans_bins`.
    pub trans: &'o mut [f32],
    /// Rotation logits, `T * rot_bins` (empty without rotation).
    pub rot: &'o mut [f32],
    /// Gripper logits, `T * grip_bins` (empty without gripper).
    pub grip: &'o mut [f32],
}

impl<'o> LogitsMut<'o> {
    /// The same buffers, borrowed for a shorter while.
    pub fn reborrow(&mut self) -> LogitsMut<'_> {
        LogitsMut {
            trans: self.trans,
            rot: self.rot,
            grip: self.grip,
        }
    }

    /// Splits a frame of `slots` slots (`[slots * nt | slots * nr | slots * ng]`) into the three
    /// branch buffers; errors when `frame` has another length.
    pub fn split_frame(spec: &HeadSpec, frame: &'o mut [f32], slots: usize) -> Result<Self> {
        let [nt, nr, ng] = bins(spec);
        check(What::Logits, slots * (nt + nr + ng), frame.len())?;
        let (trans, rest) = frame.split_at_mut(slots * nt);
        let (rot, grip) = rest.split_at_mut(slots * nr);
        Ok(LogitsMut { trans, rot, grip })
    }
}

/// A chunk's logits, borrowed: `[slots, bins]` row-major per branch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkLogits<'a> {
    trans: &'a [f32],
    rot: &'a [f32],
    grip: &'a [f32],
    bins: [usize; 3],
    slots: usize,
}

/// Translation, rotation and gripper outputs per slot of `spec`'s heatmaps.
fn bins(spec: &HeadSpec) -> [usize; 3] {
    [spec.trans_bins(), spec.rot_bins(), spec.grip_bins()]
}

fn check(what: What, expected: usize, actual: usize) -> Result<()> {
    if expected == actual {
        Ok(())
    } else {
        Err(Error::Length {
            what,
            expected,
            actual,
        })
    }
}

impl<'a> ChunkLogits<'a> {
    /// Elements of a frame of `slots` slots of `spec`: `slots * (nt + nr + ng)`.
    pub fn frame_len(spec: &HeadSpec, slots: usize) -> usize {
        slots * bins(spec).iter().sum::<usize>()
    }

    /// Branch buffers holding any number of slots (as many rows as `trans` has); the rotation
    /// and gripper buffers must hold as many.
    pub fn new(spec: &HeadSpec, trans: &'a [f32], rot: &'a [f32], grip: &'a [f32]) -> Result<Self> {
        let bins @ [nt, nr, ng] = bins(spec);
        let slots = trans.len() / nt.max(1);
        check(What::Translation, slots * nt, trans.len())?;
        check(What::Rotation, slots * nr, rot.len())?;
        check(What::Gripper, slots * ng, grip.len())?;
        Ok(ChunkLogits {
            trans,
            rot,
            grip,
            bins,
            slots,
        })
    }

    /// `slots` slots laid out as a frame `[slots * nt | slots * nr | slots * ng]` (a whole
    /// chunk is `spec.chunk()` slots).
    pub fn from_frame(spec: &HeadSpec, frame: &'a [f32], slots: usize) -> Result<Self> {
        let [nt, nr, ng] = bins(spec);
        check(What::Logits, slots * (nt + nr + ng), frame.len())?;
        let (trans, rest) = frame.split_at(slots * nt);
        let (rot, grip) = rest.split_at(slots * nr);
        ChunkLogits::new(spec, trans, rot, grip)
    }

    /// A forward pass's output buffers, read back.
    pub fn from_output(spec: &HeadSpec, out: &'a LogitsMut<'_>) -> Result<Self> {
        ChunkLogits::new(spec, out.trans, out.rot, out.grip)
    }

    /// Number of slots.
    pub fn slots(&self) -> usize {
        self.slots
    }

    /// Slot `t`, or `None` past the last one.
    pub fn slot(&self, t: usize) -> Option<SlotLogits<'a>> {
        if t >= self.slots {
            return None;
        }
        let [nt, nr, ng] = self.bins;
        let row = |v: &'a [f32], n: usize| v.get(t * n..(t + 1) * n).unwrap_or(&[]);
        Some(SlotLogits {
            trans: row(self.trans, nt),
            rot: row(self.rot, nr),
            grip: row(self.grip, ng),
        })
    }

    /// Every slot, in order.
    pub fn iter(&self) -> impl Iterator<Item = SlotLogits<'a>> + '_ {
        (0..self.slots).filter_map(|t| self.slot(t))
    }

    /// Slots `start .. start + n` as a chunk of their own (`None` past the end), e.g. one
    /// sample's chunk out of a batch's rows.
    pub fn window(&self, start: usize, n: usize) -> Option<ChunkLogits<'a>> {
        let end = start.checked_add(n).filter(|&e| e <= self.slots)?;
        let [nt, nr, ng] = self.bins;
        let rows = |v: &'a [f32], b: usize| v.get(start * b..end * b);
        Some(ChunkLogits {
            trans: rows(self.trans, nt)?,
            rot: rows(self.rot, nr)?,
            grip: rows(self.grip, ng)?,
            bins: self.bins,
            slots: n,
        })
    }
}
