//! The policy: a head and a decoder, from features to an action chunk in robot units.
//!
//! Every number comes from `actionmap-infer`'s [`Engine`]: the head's forward pass as matrix
//! products over all slots (of one observation, or of several requests batched together), then
//! each slot's action and confidence from the core's decoders (a chain decoder's whole chunk,
//! continuing the connection's previous one when it carries; see [`crate::session`]). Nothing here re-implements the
//! math; the weights file is read by `actionmap-host`.

use std::path::Path;

use actionmap_core::{Decoder, HeadSpec};
use actionmap_infer::{Engine, Workspace};

use crate::error::ServeError;

pub use actionmap_infer::{Carried, Inference};

/// A head's parameters, owned, with the decoder that reads its heatmaps.
#[derive(Debug, Clone)]
pub struct Policy {
    engine: Engine,
}

/// Buffers inference needs (activations and logits), reused across requests.
#[derive(Debug, Default)]
pub struct Scratch {
    ws: Workspace,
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
        Ok(Policy {
            engine: Engine::new(spec, params, decoder)?,
        })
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
        self.engine.spec()
    }

    /// The decoder of the heatmaps; `None` for a regression head, which has none.
    pub fn decoder(&self) -> Option<Decoder> {
        self.engine.decoder()
    }

    /// The features shape one observation must have: `[H]` per observation, `[T, H]` per slot.
    pub fn feature_shape(&self) -> Vec<usize> {
        self.engine.feature_shape()
    }

    /// Fresh buffers for [`Policy::infer`].
    pub fn scratch(&self) -> Scratch {
        Scratch::default()
    }

    /// Runs the head on one observation's features (`feature_shape()`, row-major).
    pub fn infer(
        &self,
        features: &[f32],
        scratch: &mut Scratch,
    ) -> actionmap_core::Result<Inference> {
        self.engine.infer_one(features, &mut scratch.ws)
    }

    /// Runs the head on `observations` observations' features, one after the other, in one
    /// forward pass (each weight matrix read once for all): one [`Inference`] per observation.
    pub fn infer_batch(
        &self,
        features: &[f32],
        observations: usize,
        scratch: &mut Scratch,
    ) -> actionmap_core::Result<Vec<Inference>> {
        self.engine.infer(features, observations, &mut scratch.ws)
    }

    /// Whether the decoder uses the previous chunk of the connection.
    pub fn carries(&self) -> bool {
        self.engine.carries()
    }

    /// Like [`Policy::infer`], continuing `prev`, the connection's previous chunk of which
    /// `offset` actions were executed (see `actionmap_infer::Engine::infer_after`). Returns
    /// what this chunk leaves for the next.
    pub fn infer_after(
        &self,
        features: &[f32],
        scratch: &mut Scratch,
        prev: Option<(&Carried, usize)>,
    ) -> actionmap_core::Result<(Inference, Carried)> {
        self.engine.infer_after(features, &mut scratch.ws, prev)
    }
}
