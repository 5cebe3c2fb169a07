//! Decoding a frame over several ticks, one bounded unit at a time.
//!
//! A unit is a single bounded call into the core: one slot's forward pass
//! ([`Head::forward_slot`]), one slot's decode ([`HeadSpec::decode_action`]: translation,
//! rotation, gripper; for a chain decoder [`HeadSpec::slot_modes`], the slot's modes), the start
//! of a branch's confidence pass ([`Decoder::confidence_pass`]: the logits' check and maximum),
//! or [`CONFIDENCE_BINS_PER_UNIT`] bins of it ([`ConfidencePass::advance`], the last one with
//! [`ConfidencePass::finish`]); a chain decoder ends with one more, the choice of one mode per
//! slot over the chunk ([`HeadSpec::chain_actions`], `O(T * MAX_MODES^2)`), anchored with
//! `:carry` on the plan's step at the frame's observation tick, which the controller knows
//! exactly. The controller spends [`crate::Config::units_per_tick`] units per tick, so the
//! tick's worst case is its own constant work plus that many of the costliest unit, whatever
//! the grid.
//!
//! The confidence uses the decoder's exponential switched to the core's branch-free
//! [`actionmap_core::math::exp_fast`] (within an ulp of the exact one; the gate compares it to
//! a threshold), which makes the full-grid pass behind it about 3x cheaper.

use actionmap_core::math::Exp;
use actionmap_core::{
    Action, Anchor, ChunkLogits, ChunkModes, ConfidencePass, Decoder, Head, HeadSpec, LogitsMut,
    TopK,
};

use crate::chunk::{Chunk, Step, MAX_STEPS};
use crate::event::Reject;
use crate::queue::{Frame, Payload};

/// Bins of a confidence pass one unit sums: a quarter of a 48x48x24 heatmap, about as long as
/// one decode with the fast exponential.
pub const CONFIDENCE_BINS_PER_UNIT: usize = 16_384;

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

/// The part of a slot being worked on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Forward,
    Decode,
    ConfTrans,
    ConfRot,
    /// A chain decoder's choice over the whole chunk.
    Chain,
}

/// Borrowed state a unit needs.
#[derive(Debug)]
pub struct Ctx<'c, 'a, const K: usize, const M: usize> {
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
    /// One slot's logits followed by the forward pass's scratch (features only).
    pub work: &'c mut [f32],
    /// A chain decoder's slot modes so far.
    pub modes: &'c mut ChunkModes,
    /// The plan's step at the frame's observation tick, normalized (a carrying chain's anchor).
    pub anchor: Option<Anchor>,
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
    action: Option<Action>,
    peak: f32,
    /// A chain decoder's per-slot confidences, kept until the chain has chosen.
    peaks: [f32; MAX_STEPS],
    /// The current branch's confidence pass, once started.
    pass: Option<ConfidencePass>,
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
        let stage = match frame.payload {
            Payload::Logits => Stage::Decode,
            Payload::Features => Stage::Forward,
        };
        let chunk = Chunk::new(frame.seq, frame.obs_tick);
        Ok(Job {
            frame,
            chunk,
            slot: 0,
            stage,
            action: None,
            peak: 1.0,
            peaks: [1.0; MAX_STEPS],
            pass: None,
        })
    }

    /// The frame's sequence number.
    pub fn seq(&self) -> u32 {
        self.frame.seq
    }

    /// The tick of the frame's observation.
    pub fn obs_tick(&self) -> u64 {
        self.frame.obs_tick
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
    pub fn unit<const K: usize, const M: usize>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M>,
    ) -> Progress {
        match self.try_unit(ctx) {
            Ok(Some(chunk)) => Progress::Done(chunk),
            Ok(None) => Progress::Pending,
            Err(r) => Progress::Failed(r),
        }
    }

    fn try_unit<const K: usize, const M: usize>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M>,
    ) -> Result<Option<Chunk>, Reject> {
        let s = ctx.spec;
        let t = usize::from(self.slot);
        if self.stage == Stage::Chain {
            return self.choose(ctx).map(Some);
        }
        let (slot_work, scratch) = split(ctx.work, ChunkLogits::frame_len(s, 1));
        if self.stage == Stage::Forward {
            let head = ctx.head.ok_or(Reject::NoHead)?;
            let out = LogitsMut::split_frame(s, slot_work, 1).map_err(Reject::Decode)?;
            head.forward_slot(t, self.frame.data, scratch, out)
                .map_err(Reject::Decode)?;
            self.stage = Stage::Decode;
            return Ok(None);
        }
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
        let (trans, rot) = (slot.trans, slot.rot);
        match self.stage {
            Stage::Forward | Stage::Chain => {}
            Stage::Decode => {
                if let Decoder::Chain(c) = ctx.decoder {
                    if t == 0 {
                        ctx.modes.clear();
                    }
                    let m = s
                        .slot_modes(&c.modes, slot, ctx.topk)
                        .map_err(Reject::Decode)?;
                    ctx.modes.push(m).map_err(Reject::Decode)?;
                } else {
                    let a = s
                        .decode_action(ctx.decoder, slot, ctx.topk)
                        .map_err(Reject::Decode)?;
                    self.action = Some(a);
                }
                self.stage = Stage::ConfTrans;
            }
            Stage::ConfTrans => {
                let Some(peak) = confidence(
                    &mut self.pass,
                    ctx.confidence,
                    ctx.topk,
                    &s.trans_grid,
                    trans,
                )?
                else {
                    return Ok(None);
                };
                self.peak = peak;
                if s.rot_grid.is_none() {
                    return self.finish_slot(s);
                }
                self.stage = Stage::ConfRot;
            }
            Stage::ConfRot => {
                if let Some(g) = &s.rot_grid {
                    let Some(peak) = confidence(&mut self.pass, ctx.confidence, ctx.topk, g, rot)?
                    else {
                        return Ok(None);
                    };
                    self.peak = self.peak.min(peak);
                }
                return self.finish_slot(s);
            }
        }
        Ok(None)
    }

    fn finish_slot(&mut self, s: &HeadSpec) -> Result<Option<Chunk>, Reject> {
        match self.action.take() {
            Some(a) => self
                .chunk
                .push(Step::from_action(&s.layout, &a, self.peak))?,
            None => {
                if let Some(p) = self.peaks.get_mut(usize::from(self.slot)) {
                    *p = self.peak;
                }
            }
        }
        self.slot += 1;
        self.peak = 1.0;
        self.stage = match self.frame.payload {
            Payload::Logits => Stage::Decode,
            Payload::Features => Stage::Forward,
        };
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
    fn choose<const K: usize, const M: usize>(
        &mut self,
        ctx: &mut Ctx<'_, '_, K, M>,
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

/// One unit of the confidence pass over `z` kept in `pass`: its start, or its next bins; the
/// peak mass once the pass is through.
fn confidence<const K: usize, const M: usize>(
    pass: &mut Option<ConfidencePass>,
    decoder: &Decoder,
    topk: &mut TopK<K, M>,
    grid: &actionmap_core::Grid3,
    z: &[f32],
) -> Result<Option<f32>, Reject> {
    let Some(p) = pass.as_mut() else {
        *pass = Some(decoder.confidence_pass(grid, z).map_err(Reject::Decode)?);
        return Ok(None);
    };
    if !p.advance(z, CONFIDENCE_BINS_PER_UNIT) {
        return Ok(None);
    }
    let c = p.finish(grid, z, topk).map_err(Reject::Decode)?;
    *pass = None;
    Ok(Some(c.peak_mass))
}
