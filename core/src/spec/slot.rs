//! One slot's action and confidence in one go: each branch's logits read twice, back to back.
//!
//! [`HeadSpec::decode_action`] then [`HeadSpec::slot_confidence`] read a branch's logits four
//! times (the decode's top-k pass, then the confidence's maximum, sums and top-k again). For a
//! top-k or mean decoder [`HeadSpec::decode_slot`] reuses the decode's selection, whose best
//! logit is the maximum, so the confidence adds one pass of sums right after the selection,
//! while the logits are still in cache; the other decoders take the two calls. The results are
//! those of the two calls, bit for bit (`core/tests/slot.rs`).
//!
//! ```
//! use actionmap_core::kernels::Portable;
//! use actionmap_core::math::Exp;
//! use actionmap_core::{ChunkLogits, HeadSpec, TopK};
//! let spec = HeadSpec::example()?;
//! let mut frame = vec![0.0f32; ChunkLogits::frame_len(&spec, 1)];
//! frame[spec.trans_grid.nearest([0.5, 0.0, -0.5])] = 20.0;
//! let slot = ChunkLogits::from_frame(&spec, &frame, 1)?.slot(0).unwrap();
//! let mut top = TopK::<64, 64>::new();
//! let d = spec.decoder;
//! let (action, confidence) = spec.decode_slot(&d, Exp::Exact, slot, &mut top, &Portable)?;
//! assert_eq!(action, spec.decode_action(&d, slot, &mut top)?);
//! assert_eq!(confidence, spec.slot_confidence(&d, slot, &mut top)?);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use super::HeadSpec;
use crate::confidence::{Confidence, ConfidencePass};
use crate::decode::{check_len, Decoder};
use crate::error::Result;
use crate::grid::Grid3;
use crate::kernels::Kernels;
use crate::logits::SlotLogits;
use crate::math::Exp;
use crate::spec::{Action, SlotConfidence};
use crate::topk::TopK;

impl HeadSpec {
    /// [`HeadSpec::decode_action`] under `decoder` and [`HeadSpec::slot_confidence`] under
    /// `decoder.with_exp(confidence_exp)`, with `kernels` for the full-grid passes.
    pub fn decode_slot<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        confidence_exp: Exp,
        slot: SlotLogits<'_>,
        scratch: &mut TopK<K, M>,
        kernels: &impl Kernels,
    ) -> Result<(Action, SlotConfidence)> {
        let conf = decoder.with_exp(confidence_exp);
        let (t, r) = self.branches(slot, |g, z| branch(decoder, &conf, g, z, scratch, kernels))?;
        let gripper = self.read_gripper(slot.grip)?;
        let action = self.assemble(t.0, r.map(|r| r.0), gripper);
        Ok((
            action,
            SlotConfidence {
                trans: t.1,
                rot: r.map(|r| r.1),
            },
        ))
    }
}

/// One branch's point under `decoder` and confidence under `conf` (the same decoder, perhaps
/// with another exponential).
fn branch<const K: usize, const M: usize>(
    decoder: &Decoder,
    conf: &Decoder,
    grid: &Grid3,
    z: &[f32],
    scratch: &mut TopK<K, M>,
    kernels: &impl Kernels,
) -> Result<([f32; 3], Confidence)> {
    match *decoder {
        Decoder::TopK { k, .. } | Decoder::Mean { k } => {
            decoder.validate()?;
            check_len(grid, z)?;
            let sel = scratch.select_with(z, usize::from(k).min(z.len()), kernels)?;
            let point = decoder.point(grid, sel);
            // The best selected logit is the maximum the confidence's pass would have found.
            let max = sel.iter().fold(f32::NEG_INFINITY, |m, c| m.max(c.value));
            let mut pass = ConfidencePass::new(*conf, max);
            pass.advance_with(z, z.len(), kernels);
            Ok((point, pass.finish_selected(z, sel)))
        }
        _ => Ok((
            decoder.decode_with(grid, z, scratch, kernels)?,
            conf.confidence(grid, z, scratch)?,
        )),
    }
}
