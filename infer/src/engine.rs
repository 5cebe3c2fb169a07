//! A head ready to serve: its parameters, decoder, kernels and parallelism, from features of
//! any number of observations to their action chunks and confidences.
//!
//! A chain decoder chooses its modes jointly over a chunk's slots, so it decodes each
//! observation's chunk whole ([`HeadSpec::decode_chunk`]); with a carry it also continues the
//! episode's previous chunk ([`Engine::infer_after`], one observation at a time). Every other
//! decoder decodes all slots of all observations in parallel.

use actionmap_core::coherence::ensemble_chunk;
use actionmap_core::error::{Error, What};
use actionmap_core::math::Exp;
use actionmap_core::spec::HeadKind;
use actionmap_core::{Anchor, Carry, Confidence, Decoder, Head, HeadSpec, InputMode, TopK};
use faer::Par;

use crate::decode::{decode_chunk, decode_slots, Decoded};
use crate::forward::{forward, Workspace};
use crate::gemm::{transpose_weights, Layout};
use actionmap_host::kernels::Dispatch;

/// One observation's action chunk and how sure the head is of each slot.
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

impl Inference {
    fn with_capacity(values: usize) -> Inference {
        Inference {
            actions: Vec::with_capacity(values),
            translation: Vec::new(),
            rotation: Vec::new(),
            p_close: Vec::new(),
        }
    }

    /// Appends decoded slots: their actions, confidences and gripper probabilities.
    fn push(&mut self, slots: &[Decoded]) {
        for (action, conf) in slots {
            self.actions.extend_from_slice(action.as_slice());
            if let Some(c) = conf {
                self.translation.push(c.trans);
                self.rotation.extend(c.rot);
            }
            self.p_close.extend(action.gripper.map(|g| g.p_close));
        }
    }
}

/// What a chunk leaves for the next one of the same episode (see [`Engine::infer_after`]).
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

/// A head's parameters, owned, with the decoder that reads its heatmaps.
#[derive(Clone)]
pub struct Engine {
    spec: HeadSpec,
    /// The payload with every Linear weight transposed ([`Layout::Transposed`]).
    params: Vec<f32>,
    decoder: Decoder,
    kernels: Dispatch,
    par: Par,
}

impl std::fmt::Debug for Engine {
    // Millions of parameters say nothing in a log line: show their count.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("spec", &self.spec)
            .field("params", &self.params.len())
            .field("decoder", &self.decoder)
            .field("kernels", &self.kernels)
            .finish()
    }
}

/// The exponential of the confidences' full-grid sums: [`actionmap_core::math::exp_fast`],
/// within an ulp of the exact one per term and vectorized (the exact one costs about as much
/// as the whole forward pass of a 48x48x24 head); the actions use the decoder's own.
pub const CONFIDENCE_EXP: Exp = Exp::Fast;

/// faer's parallelism over rayon's pool (one thread: sequential).
pub fn rayon_par() -> Par {
    split(rayon::current_num_threads())
}

/// faer's parallelism for products split `n` ways (0 or 1: sequential).
pub fn split(n: usize) -> Par {
    match n {
        0 | 1 => Par::Seq,
        n => Par::rayon(n),
    }
}

impl Engine {
    /// An engine over `spec` and `params`; `decoder` defaults to the head's own. Runs one
    /// inference on zero features, so a decoder the head cannot use (a k above the top-k
    /// capacity, say) fails here rather than on every request.
    pub fn new(
        spec: HeadSpec,
        params: Vec<f32>,
        decoder: Option<Decoder>,
    ) -> actionmap_core::Result<Engine> {
        let mut params = params;
        Head::new(spec.clone(), &params)?;
        transpose_weights(&spec.tensors()?, &mut params);
        let decoder = decoder.unwrap_or(spec.decoder);
        decoder.validate()?;
        let engine = Engine {
            spec,
            params,
            decoder,
            kernels: Dispatch::detect(),
            par: rayon_par(),
        };
        let zeros = vec![0.0; engine.spec.feature_len()];
        engine.infer(&zeros, 1, &mut Workspace::default())?;
        Ok(engine)
    }

    /// The same engine with other kernels (the tests and benchmarks compare them).
    pub fn with_kernels(mut self, kernels: Dispatch) -> Engine {
        self.kernels = kernels;
        self
    }

    /// The head's spec.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// The decoder of the heatmaps; `None` for a regression head, which has none.
    pub fn decoder(&self) -> Option<Decoder> {
        (self.spec.kind == HeadKind::Heatmap).then_some(self.decoder)
    }

    /// The kernels in use.
    pub fn kernels(&self) -> Dispatch {
        self.kernels
    }

    /// The features shape one observation must have: `[H]` per observation, `[T, H]` per slot.
    pub fn feature_shape(&self) -> Vec<usize> {
        let h = self.spec.in_dim as usize;
        match self.spec.input {
            InputMode::PerObservation => vec![h],
            InputMode::PerSlot => vec![self.spec.chunk(), h],
        }
    }

    /// Runs the head on `observations` observations' features (each `feature_shape()`,
    /// row-major, one after the other) in one forward pass: one [`Inference`] per observation.
    pub fn infer(
        &self,
        features: &[f32],
        observations: usize,
        ws: &mut Workspace,
    ) -> actionmap_core::Result<Vec<Inference>> {
        let head = Head::new(self.spec.clone(), &self.params)?;
        forward(
            &head,
            Layout::Transposed,
            features,
            observations,
            ws,
            self.par,
        )?;
        let s = &self.spec;
        let (t, dim) = (s.chunk(), s.layout.dim());
        let mut out: Vec<Inference> = (0..observations)
            .map(|_| Inference::with_capacity(t * dim))
            .collect();
        match s.kind {
            HeadKind::Heatmap => {
                let logits = ws.logits(&head)?;
                let decoded = decode_slots(
                    s,
                    &self.decoder,
                    Some(CONFIDENCE_EXP),
                    &logits,
                    self.kernels,
                )?;
                for (inf, slots) in out.iter_mut().zip(decoded.chunks(t)) {
                    inf.push(slots);
                }
            }
            HeadKind::Regression => {
                for (inf, rows) in out.iter_mut().zip(ws.regression().chunks(t * dim)) {
                    for row in rows.chunks_exact(dim) {
                        let action = s.decode_regression(row)?;
                        inf.actions.extend_from_slice(action.as_slice());
                        inf.p_close.extend(action.gripper.map(|g| g.p_close));
                    }
                }
            }
        }
        Ok(out)
    }

    /// [`Engine::infer`] on one observation's features.
    pub fn infer_one(
        &self,
        features: &[f32],
        ws: &mut Workspace,
    ) -> actionmap_core::Result<Inference> {
        self.infer(features, 1, ws)?.pop().ok_or(Error::Length {
            what: What::Output,
            expected: 1,
            actual: 0,
        })
    }

    /// Whether the decoder continues the episode's previous chunk (a chain with a carry).
    pub fn carries(&self) -> bool {
        matches!(self.decoder(), Some(Decoder::Chain(c)) if c.carry != Carry::Off)
    }

    /// [`Engine::infer`] on one observation, continuing `prev`, the episode's previous chunk
    /// of which `offset` actions were executed: a carrying chain prefers the mode of the step
    /// that covers the new observation's time, and `:ensemble` multiplies the heatmaps both
    /// chunks predict. Returns what this chunk leaves for the next.
    pub fn infer_after(
        &self,
        features: &[f32],
        ws: &mut Workspace,
        prev: Option<(&Carried, usize)>,
    ) -> actionmap_core::Result<(Inference, Carried)> {
        let carry = match self.decoder {
            Decoder::Chain(c) if self.spec.kind == HeadKind::Heatmap => c.carry,
            _ => Carry::Off,
        };
        if carry == Carry::Off {
            let inference = self.infer_one(features, ws)?;
            let carried = Carried {
                actions: inference.actions.clone(),
                logits: None,
            };
            return Ok((inference, carried));
        }
        let head = Head::new(self.spec.clone(), &self.params)?;
        forward(&head, Layout::Transposed, features, 1, ws, self.par)?;
        let s = &self.spec;
        if let (Carry::Ensemble, Some((p, offset))) = (carry, prev) {
            if let Some([pt, pr, pg]) = &p.logits {
                let bins = [s.trans_bins(), s.rot_bins(), s.grip_bins()];
                ensemble_chunk(
                    bins,
                    [pt, pr, pg],
                    ws.outputs_mut(),
                    offset,
                    self.decoder.exp(),
                )?;
            }
        }
        let anchor = prev.and_then(|(p, offset)| p.anchor(s, offset));
        let decoded = decode_chunk(
            s,
            &self.decoder,
            Some(CONFIDENCE_EXP),
            &ws.logits(&head)?,
            anchor.as_ref(),
            &mut TopK::<1024, 4096>::new(),
        )?;
        let mut inference = Inference::with_capacity(decoded.len() * s.layout.dim());
        inference.push(&decoded);
        let logits = (carry == Carry::Ensemble).then(|| {
            let (t, r, g) = ws.outputs();
            [t.to_vec(), r.to_vec(), g.to_vec()]
        });
        let carried = Carried {
            actions: inference.actions.clone(),
            logits,
        };
        Ok((inference, carried))
    }
}
