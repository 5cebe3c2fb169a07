//! The policy: a head and a decoder, from features to an action chunk in robot units.
//!
//! Every number comes from the core: [`Head::forward`] / [`Head::forward_regression`], then per
//! slot of the [`ChunkLogits`] [`HeadSpec::decode_action`] and [`HeadSpec::slot_confidence`] (or
//! [`HeadSpec::decode_regression`]). Nothing here re-implements the math; the weights file is
//! read by `actionmap-host`.

use std::fmt;
use std::path::Path;

use actionmap_core::coherence::ensemble_chunk;
use actionmap_core::spec::HeadKind;
use actionmap_core::{
    Action, Anchor, Carry, ChunkLogits, Confidence, Decoder, Head, HeadSpec, InputMode, LogitsMut,
    TopK,
};

use crate::error::ServeError;

/// A head's parameters, owned, with the decoder that reads its heatmaps.
#[derive(Clone)]
pub struct Policy {
    spec: HeadSpec,
    params: Vec<f32>,
    decoder: Decoder,
}

impl fmt::Debug for Policy {
    // Millions of parameters say nothing in a log line: show their count.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Policy")
            .field("spec", &self.spec)
            .field("params", &self.params.len())
            .field("decoder", &self.decoder)
            .finish()
    }
}

/// Buffers one inference at a time needs; one per connection, reused across its requests.
#[derive(Debug)]
pub struct Scratch {
    forward: Vec<f32>,
    trans: Vec<f32>,
    rot: Vec<f32>,
    /// Gripper logits of a heatmap head, or the normalized output of a regression head.
    out: Vec<f32>,
    top: Box<TopK>,
    actions: Vec<Action>,
}

/// What a chunk leaves for the next one on the same connection (see [`crate::session`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Carried {
    /// The chunk's actions `[T, D]`, robot units.
    actions: Vec<f32>,
    /// Its heatmaps as decoded (after the ensemble), when the decoder ensembles.
    logits: Option<[Vec<f32>; 3]>,
}

impl Carried {
    /// The anchor for a chunk whose observation came `offset` executed steps into this one:
    /// the step that covers that time (the last one when the client executed all of them).
    fn anchor(&self, spec: &HeadSpec, offset: usize) -> Option<Anchor> {
        let (t, dim) = (spec.chunk(), spec.layout.dim());
        let slot = if offset < t {
            offset
        } else {
            (offset == t).then(|| t - 1)?
        };
        let action = self.actions.get(slot * dim..(slot + 1) * dim)?;
        spec.anchor(action).ok()
    }
}

/// One action chunk and how sure the head is of each slot.
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// Actions `[T, D]`, row-major, robot units.
    pub actions: Vec<f32>,
    /// Per slot, the translation heatmap's confidence (empty for a regression head).
    pub translation: Vec<Confidence>,
    /// Per slot, the rotation heatmap's confidence (empty without rotation).
    pub rotation: Vec<Confidence>,
    /// Per slot, the probability that the gripper closes (empty without a gripper).
    pub p_close: Vec<f32>,
}

impl Policy {
    /// A policy over `spec` and `params`; `decoder` defaults to the head's own. Runs one
    /// inference on zero features, so a decoder the head cannot use (a k above the top-k
    /// capacity, say) fails here rather than on every request.
    pub fn new(
        spec: HeadSpec,
        params: Vec<f32>,
        decoder: Option<Decoder>,
    ) -> actionmap_core::Result<Policy> {
        Head::new(spec.clone(), &params)?;
        let decoder = decoder.unwrap_or(spec.decoder);
        decoder.validate()?;
        let policy = Policy {
            spec,
            params,
            decoder,
        };
        let zeros = vec![0.0; policy.spec.feature_len()];
        policy.infer(&zeros, &mut policy.scratch())?;
        Ok(policy)
    }

    /// Reads the weights file at `path` (see `actionmap_core::format`).
    pub fn load(path: &Path, decoder: Option<Decoder>) -> Result<Policy, ServeError> {
        let w = actionmap_host::weights::read(path)?;
        Policy::new(w.spec, w.params, decoder).map_err(|source| ServeError::Head {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The head's spec.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// The decoder of the heatmaps; `None` for a regression head, which has none.
    pub fn decoder(&self) -> Option<Decoder> {
        (self.spec.kind == HeadKind::Heatmap).then_some(self.decoder)
    }

    /// The features shape one observation must have: `[H]` per observation, `[T, H]` per slot.
    pub fn feature_shape(&self) -> Vec<usize> {
        let h = self.spec.in_dim as usize;
        match self.spec.input {
            InputMode::PerObservation => vec![h],
            InputMode::PerSlot => vec![self.spec.chunk(), h],
        }
    }

    /// Fresh buffers for [`Policy::infer`].
    pub fn scratch(&self) -> Scratch {
        let (s, t) = (&self.spec, self.spec.chunk());
        let heatmap = s.kind == HeadKind::Heatmap;
        let per_slot = |n: usize| if heatmap { t * n } else { 0 };
        Scratch {
            forward: vec![0.0; s.scratch_len()],
            trans: vec![0.0; per_slot(s.trans_bins())],
            rot: vec![0.0; per_slot(s.rot_bins())],
            out: vec![
                0.0;
                if heatmap {
                    t * s.grip_bins()
                } else {
                    t * s.layout.dim()
                }
            ],
            top: Box::new(TopK::new()),
            actions: vec![Action::default(); t],
        }
    }

    /// Whether the decoder uses the previous chunk of the connection.
    pub fn carries(&self) -> bool {
        matches!(self.decoder(), Some(Decoder::Chain(c)) if c.carry != Carry::Off)
    }

    /// Runs the head on one observation's features (`feature_shape()`, row-major).
    pub fn infer(
        &self,
        features: &[f32],
        scratch: &mut Scratch,
    ) -> actionmap_core::Result<Inference> {
        Ok(self.infer_after(features, scratch, None)?.0)
    }

    /// Like [`Policy::infer`], continuing `prev`, the connection's previous chunk of which
    /// `offset` actions were executed: a carrying chain prefers the mode of the step that covers
    /// the new observation's time, and `:ensemble` multiplies the heatmaps both chunks predict.
    /// Returns what this chunk leaves for the next.
    pub fn infer_after(
        &self,
        features: &[f32],
        scratch: &mut Scratch,
        prev: Option<(&Carried, usize)>,
    ) -> actionmap_core::Result<(Inference, Carried)> {
        // A Head borrows the parameters, so it is rebuilt per call: a spec check and a table of
        // a few dozen tensor offsets, nothing next to the forward pass.
        let head = Head::new(self.spec.clone(), &self.params)?;
        let s = &self.spec;
        let (t, dim) = (s.chunk(), s.layout.dim());
        let mut inference = Inference {
            actions: Vec::with_capacity(t * dim),
            translation: Vec::new(),
            rotation: Vec::new(),
            p_close: Vec::new(),
        };
        let Scratch {
            forward,
            trans,
            rot,
            out,
            top,
            actions,
        } = scratch;
        let carry = match self.decoder {
            Decoder::Chain(c) => c.carry,
            _ => Carry::Off,
        };
        let mut logits = None;
        match s.kind {
            HeadKind::Heatmap => {
                let outputs = LogitsMut {
                    trans: trans.as_mut_slice(),
                    rot: rot.as_mut_slice(),
                    grip: out.as_mut_slice(),
                };
                head.forward(features, forward, outputs)?;
                if let (Carry::Ensemble, Some((p, offset))) = (carry, prev) {
                    if let Some([pt, pr, pg]) = &p.logits {
                        let bins = [s.trans_bins(), s.rot_bins(), s.grip_bins()];
                        let new = [trans.as_mut_slice(), rot.as_mut_slice(), out.as_mut_slice()];
                        ensemble_chunk(bins, [pt, pr, pg], new, offset, self.decoder.exp())?;
                    }
                }
                let anchor = prev.and_then(|(p, offset)| p.anchor(s, offset));
                let chunk = ChunkLogits::new(s, trans, rot, out)?;
                let decoded =
                    s.decode_chunk(&self.decoder, &chunk, anchor.as_ref(), top, actions)?;
                for (slot, action) in chunk.iter().zip(decoded) {
                    inference.actions.extend_from_slice(action.as_slice());
                    let c = s.slot_confidence(&self.decoder, slot, top)?;
                    inference.translation.push(c.trans);
                    inference.rotation.extend(c.rot);
                    inference.p_close.extend(action.gripper.map(|g| g.p_close));
                }
                if carry == Carry::Ensemble {
                    logits = Some([trans.clone(), rot.clone(), out.clone()]);
                }
            }
            HeadKind::Regression => {
                head.forward_regression(features, forward, out)?;
                for row in out.chunks_exact(dim) {
                    let action = s.decode_regression(row)?;
                    inference.actions.extend_from_slice(action.as_slice());
                    inference.p_close.extend(action.gripper.map(|g| g.p_close));
                }
            }
        }
        let carried = Carried {
            actions: inference.actions.clone(),
            logits,
        };
        Ok((inference, carried))
    }
}
