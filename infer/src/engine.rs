//! A head ready to serve: its parameters, decoder, kernels and parallelism, from features of
//! any number of observations to their action chunks and confidences.

use actionmap_core::math::Exp;
use actionmap_core::spec::HeadKind;
use actionmap_core::{Confidence, Decoder, Head, HeadSpec, InputMode};
use faer::Par;

use crate::decode::decode_slots;
use crate::forward::{forward, Workspace};
use crate::kernels::Dispatch;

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

/// A head's parameters, owned, with the decoder that reads its heatmaps.
#[derive(Clone)]
pub struct Engine {
    spec: HeadSpec,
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
    match rayon::current_num_threads() {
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
        Head::new(spec.clone(), &params)?;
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

    /// The parameters, in payload order.
    pub fn params(&self) -> &[f32] {
        &self.params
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
        forward(&head, features, observations, ws, self.par)?;
        let s = &self.spec;
        let (t, dim) = (s.chunk(), s.layout.dim());
        let mut out: Vec<Inference> = (0..observations)
            .map(|_| Inference {
                actions: Vec::with_capacity(t * dim),
                translation: Vec::new(),
                rotation: Vec::new(),
                p_close: Vec::new(),
            })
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
                    for (action, conf) in slots {
                        inf.actions.extend_from_slice(action.as_slice());
                        if let Some(c) = conf {
                            inf.translation.push(c.trans);
                            inf.rotation.extend(c.rot);
                        }
                        inf.p_close.extend(action.gripper.map(|g| g.p_close));
                    }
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
}
