//! The policy side: a [`SimPolicy`] makes a chunk's logits, features or decoded actions at the
//! policy rate.
//!
//! Two sources. `Synthetic` plays the reaching expert of the synthetic set
//! ([`actionmap_host::synthetic::expert`]) against the observed plant, cycling through four
//! goals, and turns each slot's step into a heatmap with the core's [`synth::blob_logits`]:
//! logits like a trained head's, with no weights needed. `Replay` runs a trained head's forward
//! pass on a features file's observations in order. Nothing here allocates after construction.

use actionmap_controller::{job, Chunk, Payload, Step, AXES, MAX_STEPS};
use actionmap_core::{
    synth, Action, ActionLayout, AxisNorm, ChunkLogits, Decoder, Head, HeadKind, HeadSpec,
    InputMode, LogitsMut, TopK,
};
use actionmap_host::synthetic::{expert, EXPERT_STEP};
use actionmap_host::Dataset;

/// What the policy sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Input {
    /// Logits: the controller decodes them over ticks.
    Logits,
    /// Features: the controller runs the head's forward pass and decodes (needs `--head`).
    Features,
    /// Decoded chunks: the policy thread decodes.
    Decoded,
}

/// The spec of the synthetic source's logits: `xyz g`, a translation grid of `shape` over the
/// padded range, per-step deltas normalized by the expert's step range.
pub fn synthetic_spec(shape: [usize; 3], chunk: u16) -> actionmap_core::Result<HeadSpec> {
    let trans = AxisNorm::new(-EXPERT_STEP, EXPERT_STEP)?;
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .norm([trans, trans, trans, AxisNorm::IDENTITY])
        .trans_shape(shape)
        .pad(0.2)
        .chunk(usize::from(chunk))
        .input(InputMode::PerObservation)
        .input_dim(1)
        .widths(1, 0, 1, 0)
        .build()
}

/// The goals the synthetic expert cycles through.
const GOALS: [[f32; 3]; 4] = [
    [0.3, 0.1, 0.0],
    [-0.25, 0.2, 0.1],
    [-0.3, -0.3, -0.15],
    [0.35, -0.2, 0.12],
];

/// Where chunks come from.
pub enum Source<'h> {
    /// The reaching expert through synthetic heatmaps.
    Synthetic {
        /// Noise of the logits.
        rng: synth::Rng,
        /// Ticks per goal.
        goal_ticks: u64,
    },
    /// A trained head replaying a features file.
    Replay {
        /// The head (boxed: it holds its tensor table inline).
        head: Box<Head<'h>>,
        /// The observations.
        data: Dataset,
        /// Next sample.
        next: usize,
        /// Forward pass scratch.
        scratch: Vec<f32>,
    },
}

/// The policy side: its source, its spec, and buffers for decoding on its own side.
pub struct SimPolicy<'h> {
    source: Source<'h>,
    spec: HeadSpec,
    logits: Vec<f32>,
    features: Vec<f32>,
    topk: Box<TopK<16, 256>>,
    decoder: Decoder,
    confidence: Decoder,
    /// Every this many frames one value is NaN (0: never).
    pub corrupt_every: u32,
    /// Every this many frames the heatmaps are flattened (a lost policy; 0: never).
    pub flatten_every: u32,
    frames: u32,
}

impl<'h> SimPolicy<'h> {
    /// A simulated policy over `source` with the head's `spec`.
    pub fn new(source: Source<'h>, spec: HeadSpec) -> SimPolicy<'h> {
        let n = spec.chunk() * (spec.trans_bins() + spec.rot_bins() + spec.grip_bins());
        let features = vec![0.0; spec.feature_len()];
        SimPolicy {
            decoder: spec.decoder,
            confidence: job::confidence_decoder(&spec.decoder),
            source,
            logits: vec![0.0; n],
            features,
            topk: Box::new(TopK::new()),
            spec,
            corrupt_every: 0,
            flatten_every: 0,
            frames: 0,
        }
    }

    /// The head's spec.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// Values of a frame for `input`.
    pub fn frame_len(&self, input: Input) -> usize {
        match input {
            Input::Features => self.spec.feature_len(),
            Input::Logits | Input::Decoded => self.logits.len(),
        }
    }

    fn corrupt(&mut self) -> bool {
        self.frames = self.frames.wrapping_add(1);
        self.corrupt_every > 0 && self.frames % self.corrupt_every == 0
    }

    fn flatten(&self) -> bool {
        self.flatten_every > 0 && (self.frames + 1) % self.flatten_every == 0
    }

    /// Fills `out` with logits (or features for [`Input::Features`]) for the observation at
    /// `tick` with the plant at `pose`.
    pub fn fill(
        &mut self,
        tick: u64,
        pose: &[f32; AXES],
        input: Input,
        out: &mut [f32],
    ) -> actionmap_core::Result<Payload> {
        let payload = match input {
            Input::Features => {
                self.next_features(out)?;
                Payload::Features
            }
            Input::Logits | Input::Decoded => {
                self.logits_into(tick, pose, out)?;
                if self.flatten() {
                    out.iter_mut().for_each(|v| *v *= 0.01);
                }
                Payload::Logits
            }
        };
        if self.corrupt() {
            if let Some(v) = out.get_mut(out.len() / 3) {
                *v = f32::NAN;
            }
        }
        Ok(payload)
    }

    fn next_features(&mut self, out: &mut [f32]) -> actionmap_core::Result<()> {
        match &mut self.source {
            Source::Replay { data, next, .. } => {
                data.features_of(*next, out);
                *next = (*next + 1) % data.n;
                Ok(())
            }
            Source::Synthetic { .. } => Err(actionmap_core::Error::Shape {
                what: "features input needs a trained head (--head)",
            }),
        }
    }

    fn logits_into(
        &mut self,
        tick: u64,
        pose: &[f32; AXES],
        out: &mut [f32],
    ) -> actionmap_core::Result<()> {
        let s = &self.spec;
        let (nt, ng, n) = (s.trans_bins(), s.grip_bins(), s.chunk());
        let out = LogitsMut::split_frame(s, out, n)?;
        match &mut self.source {
            Source::Synthetic { rng, goal_ticks } => {
                let goal = GOALS[(tick / *goal_ticks) as usize % GOALS.len()];
                let mut p = [pose[0], pose[1], pose[2]];
                for t in 0..n {
                    let (step, close) = expert(p, goal);
                    let u: [f32; 3] = std::array::from_fn(|i| s.norm[i].normalize(step[i]));
                    let slot = out.trans.get_mut(t * nt..(t + 1) * nt).unwrap_or(&mut []);
                    synth::blob_logits(&s.trans_grid, u, 0.1, 0.3, rng, slot)?;
                    if let Some(g) = out.grip.get_mut(t * ng) {
                        *g = if close { 4.0 } else { -4.0 } + rng.normal();
                    }
                    for i in 0..3 {
                        p[i] += step[i];
                    }
                }
                Ok(())
            }
            Source::Replay {
                head,
                data,
                next,
                scratch,
            } => {
                data.features_of(*next, &mut self.features);
                *next = (*next + 1) % data.n;
                head.forward(&self.features, scratch, out)
            }
        }
    }

    /// A decoded chunk for the observation at `tick`, decoded on the policy's side.
    pub fn decoded(
        &mut self,
        seq: u32,
        tick: u64,
        pose: &[f32; AXES],
    ) -> actionmap_core::Result<Chunk> {
        let mut logits = std::mem::take(&mut self.logits);
        let filled = self.logits_into(tick, pose, &mut logits);
        if self.flatten() {
            logits.iter_mut().for_each(|v| *v *= 0.01);
        }
        let chunk = filled.and_then(|()| self.decode(seq, tick, &logits));
        self.logits = logits;
        let mut chunk = chunk?;
        if self.corrupt() {
            if let Some(s) = chunk.steps.first_mut() {
                s.delta[0] = f32::NAN;
            }
        }
        Ok(chunk)
    }

    fn decode(&mut self, seq: u32, tick: u64, logits: &[f32]) -> actionmap_core::Result<Chunk> {
        let s = &self.spec;
        let mut chunk = Chunk::new(seq, tick);
        let logits = ChunkLogits::from_frame(s, logits, s.chunk())?;
        let mut actions = [Action::default(); MAX_STEPS];
        let decoded = s.decode_chunk(&self.decoder, &logits, None, &mut self.topk, &mut actions)?;
        for (slot, a) in logits.iter().zip(decoded) {
            let peak = s
                .slot_confidence(&self.confidence, slot, &mut self.topk)?
                .peak_mass();
            // The chunk holds the head's chunk (checked by the controller at start-up).
            let _ = chunk.push(Step::from_action(&s.layout, a, peak));
        }
        Ok(chunk)
    }
}
