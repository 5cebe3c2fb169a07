//! Decoding a frame over several ticks, one bounded unit at a time.
//!
//! A unit is a bounded step of one of the core's resumable passes, its size set by
//! [`crate::Config::unit`]: for a features frame, [`UnitSize::forward_macs`] multiply-adds of
//! a slot's forward pass ([`Head::advance_slot`], whole rows of a layer); then, per branch
//! (translation, then rotation), [`UnitSize::decode_bins`] logits of its top-k selection
//! ([`TopK::advance`]: chunk maxima, ranking, visits), and one more unit that makes the point
//! ([`Decoder::point`]) or, for a mode-seeking or chain decoder, the modes
//! ([`actionmap_core::ModeParams::cluster`]); then [`UnitSize::confidence_bins`] bins of the
//! branch's confidence ([`ConfidencePass::advance`], started from the selection's maximum,
//! finished from the selection or the modes). A slot's last unit reads the gripper and makes
//! the step; a chain decoder ends with one more, the choice of one mode per slot over the chunk
//! ([`HeadSpec::chain_actions`], `O(T * MAX_MODES^2)`), anchored with `:carry` on the plan's
//! step at the frame's observation tick, which the controller knows exactly. The controller
//! spends at most [`crate::Config::units_per_tick`] units per tick (all of them, or with
//! [`crate::Pace::Spread`] the frame's units spread over the ticks until it is due), so the
//! tick's worst case is its own constant work plus that many of the costliest unit, whatever
//! the grid. Every decoder but the full-grid soft-argmax selects, and only those are run here.
//!
//! The confidence uses the decoder's exponential switched to the core's branch-free
//! [`actionmap_core::math::exp_fast`] (within an ulp of the exact one; the gate compares it to
//! a threshold), which makes the full-grid pass behind it about 3x cheaper, and sums the peak
//! mass's normalizer alone ([`ConfidencePass::peak_mass_only`]: the gate never reads the
//! entropy).

use actionmap_core::error::What;
use actionmap_core::kernels::Kernels;
use actionmap_core::math::Exp;
use actionmap_core::{
    Action, Anchor, ChunkLogits, ChunkModes, ConfidencePass, Decoder, Head, HeadSpec, LogitsMut,
    Modes, SlotModes, SlotPass, TopK,
};

use crate::chunk::{Chunk, Step, MAX_STEPS};
use crate::config::UnitSize;
use crate::event::Reject;
use crate::queue::{Frame, Payload};

/// What the next unit of a job does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnitKind {
    /// A step of a slot's forward pass.
    Forward,
    /// A step of a branch's top-k decode.
    Decode,
    /// A step of a branch's confidence.
    Confidence,
    /// A chain decoder's choice over the chunk.
    Chain,
}

/// What a unit of work left.
// No allocator to box the chunk into; it moves by value once per decoded frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// More units to go.
    Pending,
    /// The frame is decoded.
    Done(Chunk),
    /// The core refused the frame.
    Failed(Reject),
}

/// A heatmap branch of a slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Branch {
    Trans,
    Rot,
}

/// The part of a slot being worked on.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Forward(SlotPass),
    /// The branch's top-k selection, once started.
    Decode(Branch, bool),
    Confidence(Branch, ConfidencePass),
    /// A chain decoder's choice over the whole chunk.
    Chain,
}

/// What the decode of a branch found: its point, or its modes.
// No allocator to box the modes into; a job holds two of these.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
enum Found {
    Point([f32; 3]),
    Modes(Modes),
}

/// Borrowed state a unit needs.
#[derive(Debug)]
pub struct Ctx<'c, 'a, const K: usize, const M: usize, Kr: Kernels> {
    /// The head's spec.
    pub spec: &'c HeadSpec,
    /// The head, for features.
    pub head: Option<&'c Head<'a>>,
    /// Decoder of the actions.
    pub decoder: &'c Decoder,
    /// Decoder of the confidence (the same, with the fast exponential).
    pub confidence: &'c Decoder,
    /// Top-k scratch.
    pub topk: &'c mut TopK<K, M>,
    /// The size of each kind of unit.
    pub unit: UnitSize,
    /// One slot's logits followed by the forward pass's scratch (features only).
    pub work: &'c mut [f32],
    /// A chain decoder's slot modes so far.
    pub modes: &'c mut ChunkModes,
    /// The plan's step at the frame's observation tick, normalized (a carrying chain's anchor).
    pub anchor: Option<Anchor>,
    /// The full-grid passes of the decode and the confidence.
    pub kernels: &'c Kr,
}

/// `decoder` with the fast exponential, for the confidence pass.
pub fn confidence_decoder(decoder: &Decoder) -> Decoder {
    decoder.with_exp(Exp::Fast)
}

/// Elements of a frame's data for `payload`, or `None` for features without a head.
pub fn frame_len(spec: &HeadSpec, payload: Payload, with_head: bool) -> Option<usize> {
    match payload {
        Payload::Logits => Some(ChunkLogits::frame_len(spec, spec.chunk())),
        Payload::Features => with_head.then(|| spec.feature_len()),
    }
}

/// `v` split at `mid`, or at its end when shorter (lengths are checked when a job starts; a
/// short slice then makes the core report the length).
fn split(v: &mut [f32], mid: usize) -> (&mut [f32], &mut [f32]) {
    let mid = mid.min(v.len());
    v.split_at_mut(mid)
}

/// A frame being decoded into a chunk.
#[derive(Debug)]
pub struct Job<'f> {
    frame: Frame<'f>,
    chunk: Chunk,
    slot: u16,
    stage: Stage,
    trans: Found,
    rot: Option<Found>,
    peak: f32,
    /// A chain decoder's per-slot confidences, kept until the chain has chosen.
    peaks: [f32; MAX_STEPS],
}

/// The first stage of a slot of a frame with `payload`.
fn first_stage(payload: Payload, slot: u16) -> Stage {
    match payload {
        Payload::Logits => Stage::Decode(Branch::Trans, false),
        Payload::Features => Stage::Forward(SlotPass::new(usize::from(slot))),
    }
}

impl<'f> Job<'f> {
    /// Starts decoding `frame`; a frame of the wrong length (or features without a head) is
    /// refused and handed back.
    pub fn new(
        frame: Frame<'f>,
        spec: &HeadSpec,
        with_head: bool,
    ) -> Result<Job<'f>, (Reject, Frame<'f>)> {
        let Some(expected) = frame_len(spec, frame.payload, with_head) else {
            return Err((Reject::NoHead, frame));
        };
        if frame.data.len() != expected {
            let actual = frame.data.len();
            return Err((Reject::FrameLength { expected, actual }, frame));
        }
        let chunk = Chunk::new(frame.seq, frame.obs_tick);
        Ok(Job {
            stage: first_stage(frame.payload, 0),
            frame,
            chunk,
            slot: 0,
            trans: Found::Point([0.0; 3]),
            rot: None,
            peak: 1.0,
            peaks: [1.0; MAX_STEPS],
        })
    }

    /// The frame's sequence number.
    pub fn seq(&self) -> u32 {
        self.frame.seq
    }

    /// What the frame holds.
    pub fn payload(&self) -> Payload {
        self.frame.payload
    }

    /// The tick of the frame's observation.
    pub fn obs_tick(&self) -> u64 {
        self.frame.obs_tick
    }

    /// What the next unit does.
    pub fn next_kind(&self) -> UnitKind {
        match self.stage {
            Stage::Forward(_) => UnitKind::Forward,
            Stage::Decode(..) => UnitKind::Decode,
            Stage::Confidence(..) => UnitKind::Confidence,
            Stage::Chain => UnitKind::Chain,
        }
    }

    /// Whether the next unit is a chain's choice (the one that reads the anchor).
    pub fn chooses_next(&self) -> bool {
        self.stage == Stage::Chain
    }

    /// Ends the job, giving back the frame's buffer.
    pub fn into_buffer(self) -> &'f mut [f32] {
        self.frame.data
    }

    /// Does one unit of work.
    pub fn unit<const K: usize, const M: usize, Kr: Kernels>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M, Kr>,
    ) -> Progress {
        match self.try_unit(ctx) {
            Ok(Some(chunk)) => Progress::Done(chunk),
            Ok(None) => Progress::Pending,
            Err(r) => Progress::Failed(r),
        }
    }

    fn try_unit<const K: usize, const M: usize, Kr: Kernels>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M, Kr>,
    ) -> Result<Option<Chunk>, Reject> {
        let s = ctx.spec;
        let t = usize::from(self.slot);
        let (slot_work, scratch) = split(ctx.work, ChunkLogits::frame_len(s, 1));
        let (mut pass, branch, started) = match self.stage {
            Stage::Chain => return self.choose(ctx).map(Some),
            Stage::Forward(mut pass) => {
                let head = ctx.head.ok_or(Reject::NoHead)?;
                let out = LogitsMut::split_frame(s, slot_work, 1).map_err(Reject::Decode)?;
                let macs = ctx.unit.forward_macs as usize;
                let done = head
                    .advance_slot(&mut pass, self.frame.data, scratch, out, macs)
                    .map_err(Reject::Decode)?;
                self.stage = if done {
                    Stage::Decode(Branch::Trans, false)
                } else {
                    Stage::Forward(pass)
                };
                return Ok(None);
            }
            Stage::Decode(b, started) => (None, b, started),
            Stage::Confidence(b, pass) => (Some(pass), b, true),
        };
        // This slot's logits: in the frame, or in the work buffer after the forward pass.
        let (logits, k) = match self.frame.payload {
            Payload::Logits => (ChunkLogits::from_frame(s, self.frame.data, s.chunk()), t),
            Payload::Features => (ChunkLogits::from_frame(s, slot_work, 1), 0),
        };
        let slot = logits
            .map_err(Reject::Decode)?
            .slot(k)
            .ok_or(Reject::FrameLength {
                expected: s.chunk(),
                actual: t,
            })?;
        let (grid, z, what) = match (branch, s.decoded_rot_grid()) {
            (Branch::Rot, Some(g)) => (g, slot.rot, What::Rotation),
            _ => (&s.trans_grid, slot.trans, What::Translation),
        };
        let fail = |e: actionmap_core::Error| Reject::Decode(e.in_branch(what));
        let Some(p) = pass.as_mut() else {
            // A step of the branch's top-k decode; one more unit makes the point or the modes
            // (for a chain, the clustering costs about as much as a step) and starts the
            // confidence.
            if !started {
                let k = ctx.decoder.top_k().min(z.len());
                ctx.topk.start(z.len(), k).map_err(fail)?;
            }
            if !started || !ctx.topk.is_done() {
                ctx.topk
                    .advance_with(z, ctx.unit.decode_bins as usize, ctx.kernels)
                    .map_err(fail)?;
                self.stage = Stage::Decode(branch, true);
                return Ok(None);
            }
            let found = match ctx.decoder.mode_params() {
                Some(m) => Found::Modes(m.cluster(grid, ctx.topk.selected_mut())),
                None => Found::Point(ctx.decoder.point(grid, ctx.topk.selected())),
            };
            match branch {
                Branch::Trans => (self.trans, self.rot) = (found, None),
                Branch::Rot => self.rot = Some(found),
            }
            let c = ctx
                .confidence
                .confidence_after(grid, z, ctx.topk.selected());
            // The gate reads the peak mass only.
            self.stage = Stage::Confidence(branch, c.map_err(fail)?.peak_mass_only());
            return Ok(None);
        };
        // A step of the branch's confidence; its last reads the peak mass.
        if !p.advance_with(z, ctx.unit.confidence_bins as usize, ctx.kernels) {
            self.stage = Stage::Confidence(branch, *p);
            return Ok(None);
        }
        let found = match branch {
            Branch::Trans => Some(self.trans),
            Branch::Rot => self.rot,
        };
        let c = match found {
            Some(Found::Modes(m)) => p.finish_modes(z, &m),
            _ => p.finish_selected(z, ctx.topk.selected()),
        };
        self.peak = self.peak.min(c.peak_mass);
        if branch == Branch::Trans && s.decoded_rot_grid().is_some() {
            self.stage = Stage::Decode(Branch::Rot, false);
            return Ok(None);
        }
        let gripper = s.read_gripper(slot.grip).map_err(Reject::Decode)?;
        self.finish_slot(ctx, gripper)
    }

    fn finish_slot<const K: usize, const M: usize, Kr: Kernels>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M, Kr>,
        gripper: Option<actionmap_core::Gripper>,
    ) -> Result<Option<Chunk>, Reject> {
        let s = ctx.spec;
        let point = |f: Found| match f {
            Found::Point(p) => Ok(p),
            Found::Modes(_) => Err(Reject::Decode(actionmap_core::Error::DecoderText)),
        };
        let modes = |f: Found| match f {
            Found::Modes(m) => Ok(m),
            Found::Point(_) => Err(Reject::Decode(actionmap_core::Error::DecoderText)),
        };
        if matches!(ctx.decoder, Decoder::Chain(_)) {
            if self.slot == 0 {
                ctx.modes.clear();
            }
            let m = SlotModes {
                trans: modes(self.trans)?,
                rot: self.rot.map(modes).transpose()?,
                gripper,
            };
            ctx.modes.push(m).map_err(Reject::Decode)?;
            if let Some(p) = self.peaks.get_mut(usize::from(self.slot)) {
                *p = self.peak;
            }
        } else {
            let strongest = |f: Found| match f {
                Found::Modes(m) => m.strongest().map(|m| m.point).ok_or(Reject::Decode(
                    actionmap_core::Error::Length {
                        what: What::Logits,
                        expected: 1,
                        actual: 0,
                    },
                )),
                f => point(f),
            };
            let trans = strongest(self.trans)?;
            let rot = self.rot.map(strongest).transpose()?;
            let a = s.assemble(trans, rot, gripper);
            self.chunk
                .push(Step::from_action(&s.layout, &a, self.peak))?;
        }
        self.slot += 1;
        self.peak = 1.0;
        self.stage = first_stage(self.frame.payload, self.slot);
        if usize::from(self.slot) < s.chunk() {
            return Ok(None);
        }
        if self.chunk.steps.len() < s.chunk() {
            // A chain decoder's slots have modes, not steps yet: one more unit chooses.
            self.stage = Stage::Chain;
            return Ok(None);
        }
        Ok(Some(self.take_chunk()))
    }

    /// The chain's choice over the chunk's modes, then the chunk of its steps.
    fn choose<const K: usize, const M: usize, Kr: Kernels>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M, Kr>,
    ) -> Result<Chunk, Reject> {
        let Decoder::Chain(params) = ctx.decoder else {
            return Err(Reject::Decode(actionmap_core::Error::DecoderText));
        };
        let s = ctx.spec;
        let mut actions = [Action::default(); MAX_STEPS];
        let chosen = s
            .chain_actions(params, ctx.modes, ctx.anchor.as_ref(), &mut actions)
            .map_err(Reject::Decode)?;
        for (a, &peak) in chosen.iter().zip(&self.peaks) {
            self.chunk.push(Step::from_action(&s.layout, a, peak))?;
        }
        Ok(self.take_chunk())
    }

    fn take_chunk(&mut self) -> Chunk {
        core::mem::replace(
            &mut self.chunk,
            Chunk::new(self.frame.seq, self.frame.obs_tick),
        )
    }
}
