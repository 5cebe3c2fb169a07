//! Every slot of a forward pass decoded, in parallel, each slot's action and confidence in one
//! go ([`HeadSpec::decode_slot`]) with the CPU's kernels; a chain decoder, which chooses its
//! modes jointly over a chunk, decodes each observation's chunk whole
//! ([`HeadSpec::decode_chunk`]), in parallel over the observations.

use actionmap_core::error::{Error, What};
use actionmap_core::math::Exp;
use actionmap_core::{Action, Anchor, ChunkLogits, Decoder, HeadSpec, SlotConfidence, TopK};
use rayon::prelude::*;

use actionmap_host::kernels::Dispatch;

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
    if let Decoder::Chain(_) = decoder {
        return decode_chunks(spec, decoder, confidence, logits);
    }
    (0..logits.slots())
        .into_par_iter()
        .map_init(
            || Box::new(TopK::<1024, 4096>::new()),
            |top, t| {
                let slot = logits.slot(t).ok_or(Error::Length {
                    what: What::Logits,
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

/// [`decode_slots`] for a chain decoder: each observation's `spec.chunk()` slots as one chunk.
fn decode_chunks(
    spec: &HeadSpec,
    decoder: &Decoder,
    confidence: Option<Exp>,
    logits: &ChunkLogits<'_>,
) -> actionmap_core::Result<Vec<Decoded>> {
    let (t, slots) = (spec.chunk().max(1), logits.slots());
    let starts: Vec<usize> = (0..slots).step_by(t).collect();
    let chunks: Vec<actionmap_core::Result<Vec<Decoded>>> = starts
        .into_par_iter()
        .map_init(
            || Box::new(TopK::<1024, 4096>::new()),
            |top, start| {
                let n = t.min(slots - start);
                let chunk = logits.window(start, n).ok_or(Error::Length {
                    what: What::Logits,
                    expected: start + n,
                    actual: slots,
                })?;
                decode_chunk(spec, decoder, confidence, &chunk, None, top)
            },
        )
        .collect();
    let mut out = Vec::with_capacity(slots);
    for c in chunks {
        out.extend(c?);
    }
    Ok(out)
}

/// One chunk decoded whole with `decoder` (from `anchor`, when a chain carries), and with
/// `confidence = Some(exp)` each slot's confidence under `decoder.with_exp(exp)`.
pub fn decode_chunk<const K: usize, const M: usize>(
    spec: &HeadSpec,
    decoder: &Decoder,
    confidence: Option<Exp>,
    chunk: &ChunkLogits<'_>,
    anchor: Option<&Anchor>,
    top: &mut TopK<K, M>,
) -> actionmap_core::Result<Vec<Decoded>> {
    let mut actions = vec![Action::default(); chunk.slots()];
    spec.decode_chunk(decoder, chunk, anchor, top, &mut actions)?;
    let conf = confidence.map(|exp| decoder.with_exp(exp));
    chunk
        .iter()
        .zip(actions)
        .map(|(slot, action)| {
            let c = conf
                .map(|c| spec.slot_confidence(&c, slot, top))
                .transpose()?;
            Ok((action, c))
        })
        .collect()
}
