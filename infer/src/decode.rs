//! Every slot of a forward pass decoded, in parallel, each slot's action and confidence in one
//! go ([`HeadSpec::decode_slot`]) with the CPU's kernels.

use actionmap_core::math::Exp;
use actionmap_core::{Action, ChunkLogits, Decoder, HeadSpec, SlotConfidence, TopK};
use rayon::prelude::*;

use crate::kernels::Dispatch;

/// One slot's action and, when asked for, its confidence.
pub type Decoded = (Action, Option<SlotConfidence>);

/// Decodes every slot of `logits` with `decoder`; with `confidence = Some(exp)` also each
/// slot's confidence under `decoder.with_exp(exp)`. Slots run in parallel on rayon's pool.
pub fn decode_slots(
    spec: &HeadSpec,
    decoder: &Decoder,
    confidence: Option<Exp>,
    logits: &ChunkLogits<'_>,
    kernels: Dispatch,
) -> actionmap_core::Result<Vec<Decoded>> {
    (0..logits.slots())
        .into_par_iter()
        .map_init(
            || Box::new(TopK::<1024, 4096>::new()),
            |top, t| {
                let slot = logits.slot(t).ok_or(actionmap_core::Error::Length {
                    what: actionmap_core::error::What::Logits,
                    expected: logits.slots(),
                    actual: t,
                })?;
                match confidence {
                    Some(exp) => {
                        let (a, c) = spec.decode_slot(decoder, exp, slot, top, &kernels)?;
                        Ok((a, Some(c)))
                    }
                    None => Ok((spec.decode_action_with(decoder, slot, top, &kernels)?, None)),
                }
            },
        )
        .collect()
}
