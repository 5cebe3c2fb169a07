//! One slot's forward pass in bounded steps, for a control loop that may spend only so much
//! per tick.
//!
//! A [`SlotPass`] is where the pass is: the input (checked, embedded and normalized, `O(H)`),
//! then every layer in order, each in runs of whole rows (the trunk's projection, each residual
//! block's LayerNorm and rows, the branches' hidden and output layers, the gripper). A step
//! computes at most about `macs` multiply-adds (at least one row); each row is the very dot
//! product of the one-shot layer, so any split gives the same logits to the bit.
//! [`Head::forward_slot`] and the trunk of [`Head::forward`] run it in one go.
//!
//! ```
//! use actionmap_core::{Head, HeadSpec, LogitsMut, SlotPass};
//! let spec = HeadSpec::example()?;
//! let params: Vec<f32> = (0..spec.param_count()?).map(|i| (i % 7) as f32 * 0.01).collect();
//! let head = Head::new(spec, &params)?;
//! let s = head.spec();
//! let features = vec![0.5f32; s.feature_len()];
//! let mut scratch = vec![0.0; s.slot_scratch_len()];
//! let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
//! let mut whole = vec![0.0; nt + nr + ng];
//! head.forward_slot(1, &features, &mut scratch, LogitsMut::split_frame(s, &mut whole, 1)?)?;
//! let mut split = vec![0.0; nt + nr + ng];
//! let mut pass = SlotPass::new(1);
//! while !head.advance_slot(&mut pass, &features, &mut scratch, LogitsMut::split_frame(s, &mut split, 1)?, 100)? {}
//! assert_eq!(split, whole);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Error, Result, What};
use crate::head::Head;
use crate::logits::LogitsMut;
use crate::math;
use crate::nn;
use crate::spec::{InputMode, Kind, Param};

/// The part of a slot's forward pass a step works on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Input,
    InProj,
    BlockNorm(u8),
    Block(u8),
    TransHidden,
    TransOut,
    RotHidden,
    RotOut,
    Grip,
    Done,
}

/// Where one slot's forward pass is: its stage and, within a layer, the next row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlotPass {
    slot: usize,
    stage: Stage,
    row: usize,
}

impl SlotPass {
    /// The forward pass of slot `slot`, not yet begun.
    pub fn new(slot: usize) -> SlotPass {
        SlotPass {
            slot,
            stage: Stage::Input,
            row: 0,
        }
    }

    /// Whether every layer has run.
    pub fn is_done(&self) -> bool {
        self.stage == Stage::Done
    }

    /// Whether the trunk is still running (the branches come next).
    fn in_trunk(&self) -> bool {
        matches!(
            self.stage,
            Stage::Input | Stage::InProj | Stage::BlockNorm(_) | Stage::Block(_)
        )
    }
}

/// The scratch of a slot: the input, the trunk's activations, the block's normalized copy and
/// the branch's hidden layer.
struct SlotScratch<'s> {
    x: &'s mut [f32],
    act: &'s mut [f32],
    tmp: &'s mut [f32],
    branch: &'s mut [f32],
}

/// Copies `src` into `dst` element by element (lengths are checked by the caller).
fn copy(dst: &mut [f32], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s;
    }
}

impl Head<'_> {
    /// Runs at least one step of `pass` (at most about `macs` multiply-adds, whole rows; see
    /// [`crate::slot_pass`]) writing slot logits `[bins]` per branch to `out`; returns whether
    /// the pass is done. `scratch` holds at least [`crate::HeadSpec::slot_scratch_len`]
    /// elements and must be left alone between steps.
    pub fn advance_slot(
        &self,
        pass: &mut SlotPass,
        features: &[f32],
        scratch: &mut [f32],
        mut out: LogitsMut<'_>,
        macs: usize,
    ) -> Result<bool> {
        let s = self.spec();
        self.check_heatmap(1, &out)?;
        self.check_inputs(features, scratch, s.slot_scratch_len())?;
        self.step(pass, features, scratch, Some(&mut out), macs)?;
        Ok(pass.is_done())
    }

    /// The trunk for slot `t` in one go: returns its output and the rest of the scratch (the
    /// callers have checked the lengths of `features` and `scratch`).
    pub(crate) fn trunk<'s>(
        &self,
        t: usize,
        features: &[f32],
        scratch: &'s mut [f32],
    ) -> Result<(&'s mut [f32], &'s mut [f32])> {
        let mut pass = SlotPass::new(t);
        while pass.in_trunk() {
            self.step(&mut pass, features, scratch, None, usize::MAX)?;
        }
        let s = self.split_scratch(scratch)?;
        Ok((s.act, s.branch))
    }

    /// Splits a slot's scratch into its parts.
    fn split_scratch<'s>(&self, scratch: &'s mut [f32]) -> Result<SlotScratch<'s>> {
        let s = self.spec();
        let (h, d) = (s.in_dim as usize, s.hidden as usize);
        let short = Error::Length {
            what: What::Scratch,
            expected: h + 2 * d,
            actual: scratch.len(),
        };
        let (x, rest) = scratch.split_at_mut_checked(h).ok_or(short)?;
        let (act, rest) = rest.split_at_mut_checked(d).ok_or(short)?;
        let (tmp, branch) = rest.split_at_mut_checked(d).ok_or(short)?;
        Ok(SlotScratch {
            x,
            act,
            tmp,
            branch,
        })
    }

    /// One step of `pass`; `out` is needed from the branches on.
    fn step(
        &self,
        pass: &mut SlotPass,
        features: &[f32],
        scratch: &mut [f32],
        out: Option<&mut LogitsMut<'_>>,
        macs: usize,
    ) -> Result<()> {
        let s = self.spec();
        let t = pass.slot;
        if t >= s.chunk() {
            return Err(Error::Length {
                what: What::Features,
                expected: s.chunk(),
                actual: t + 1,
            });
        }
        let sc = self.split_scratch(scratch)?;
        let (th, rh) = (s.trans_hidden as usize, s.rot_hidden as usize);
        let next_block = |b: u8| {
            if b < s.blocks {
                Stage::BlockNorm(b)
            } else {
                Stage::TransHidden
            }
        };
        // A layer's next rows; moves to `next` after its last.
        let rows = |pass: &mut SlotPass,
                    p: Param,
                    x: &[f32],
                    y: &mut [f32],
                    relu: Option<bool>,
                    next: Stage| {
            let (w, b) = (self.tensor(p, Kind::Weight), self.tensor(p, Kind::Bias));
            let n_in = x.len().max(1);
            let end = pass.row.saturating_add((macs / n_in).max(1)).min(b.len());
            let (from, upto) = (pass.row.min(end), end);
            let w = w.get(from * n_in..upto * n_in).unwrap_or(&[]);
            let (b, y) = (
                b.get(from..upto).unwrap_or(&[]),
                y.get_mut(from..upto).unwrap_or(&mut []),
            );
            match relu {
                Some(relu) => nn::linear(w, b, x, y, relu),
                None => nn::residual_relu(w, b, x, y),
            }
            pass.row = upto;
            if upto >= self.tensor(p, Kind::Bias).len() {
                (pass.stage, pass.row) = (next, 0);
            }
        };
        match (pass.stage, out) {
            (Stage::Input, _) => {
                let h = s.in_dim as usize;
                let start = if s.input == InputMode::PerSlot {
                    t * h
                } else {
                    0
                };
                let f = features.get(start..start + h).unwrap_or(&[]);
                if let Err(Error::NonFinite { what, index }) = math::check_finite(f, What::Features)
                {
                    return Err(Error::NonFinite {
                        what,
                        index: start + index,
                    });
                }
                copy(sc.x, f);
                self.standardize(sc.x);
                if s.input == InputMode::PerObservation {
                    let e = self
                        .tensor(Param::SlotEmbed, Kind::Weight)
                        .get(t * h..(t + 1) * h)
                        .unwrap_or(&[]);
                    for (xi, &ei) in sc.x.iter_mut().zip(e) {
                        *xi += ei;
                    }
                }
                self.layer_norm(Param::InNorm, sc.x);
                pass.stage = Stage::InProj;
            }
            (Stage::InProj, _) => {
                rows(pass, Param::InProj, sc.x, sc.act, Some(true), next_block(0))
            }
            (Stage::BlockNorm(b), _) => {
                copy(sc.tmp, sc.act);
                self.layer_norm(Param::BlockNorm(b), sc.tmp);
                pass.stage = Stage::Block(b);
            }
            (Stage::Block(b), _) => {
                let next = next_block(b.saturating_add(1));
                rows(pass, Param::BlockLinear(b), sc.tmp, sc.act, None, next);
            }
            (Stage::Done, _) => {}
            (_, None) => {
                return Err(Error::Shape {
                    what: "a slot pass's branches need its output buffers",
                })
            }
            (Stage::TransHidden, Some(_)) => {
                let hid = sc.branch.get_mut(..th).unwrap_or(&mut []);
                rows(
                    pass,
                    Param::TransHidden,
                    sc.act,
                    hid,
                    Some(true),
                    Stage::TransOut,
                );
            }
            (Stage::TransOut, Some(out)) => {
                let next = if s.rot_grid.is_some() {
                    Stage::RotHidden
                } else {
                    Stage::Grip
                };
                let hid = sc.branch.get(..th).unwrap_or(&[]);
                rows(pass, Param::TransOut, hid, out.trans, Some(false), next);
            }
            (Stage::RotHidden, Some(_)) => {
                let hid = sc.branch.get_mut(..rh).unwrap_or(&mut []);
                rows(
                    pass,
                    Param::RotHidden,
                    sc.act,
                    hid,
                    Some(true),
                    Stage::RotOut,
                );
            }
            (Stage::RotOut, Some(out)) => {
                let hid = sc.branch.get(..rh).unwrap_or(&[]);
                rows(pass, Param::RotOut, hid, out.rot, Some(false), Stage::Grip);
            }
            (Stage::Grip, Some(out)) => {
                if s.grip_bins > 0 {
                    rows(
                        pass,
                        Param::Grip,
                        sc.act,
                        out.grip,
                        Some(false),
                        Stage::Done,
                    );
                } else {
                    pass.stage = Stage::Done;
                }
            }
        }
        Ok(())
    }
}
