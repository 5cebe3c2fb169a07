//! AdamW (decoupled weight decay, PyTorch's defaults) and the learning-rate schedules.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Learning-rate schedule; its text form is `constant` or `cosine`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Schedule {
    /// The OFT recipe: constant.
    Constant,
    /// The pi0.5 recipe: linear warm-up, then cosine from `lr` down to `lr_end`.
    Cosine,
}

impl std::fmt::Display for Schedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Schedule::Constant => "constant",
            Schedule::Cosine => "cosine",
        })
    }
}

impl std::str::FromStr for Schedule {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "constant" => Ok(Schedule::Constant),
            "cosine" => Ok(Schedule::Cosine),
            _ => Err(format!("schedule {s:?}: expected constant or cosine")),
        }
    }
}

/// Learning rate at `step` (0-based) of `steps`.
pub fn learning_rate(
    schedule: Schedule,
    lr: f32,
    lr_end: f32,
    warmup: usize,
    step: usize,
    steps: usize,
) -> f32 {
    if step < warmup {
        return lr * (step + 1) as f32 / warmup as f32;
    }
    match schedule {
        Schedule::Constant => lr,
        Schedule::Cosine => {
            let span = steps.saturating_sub(warmup).max(1) as f32;
            let t = ((step - warmup) as f32 / span).min(1.0);
            lr_end + 0.5 * (lr - lr_end) * (1.0 + (std::f32::consts::PI * t).cos())
        }
    }
}

/// AdamW state: first and second moments in the parameters' layout.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AdamW {
    /// Steps taken.
    pub t: u64,
    /// First moment.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
    /// Decoupled weight decay.
    pub weight_decay: f32,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl AdamW {
    /// Zeroed moments for `n` parameters.
    pub fn new(n: usize, weight_decay: f32) -> Self {
        AdamW {
            t: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
            weight_decay,
        }
    }

    /// One update of `params` with `grads` at learning rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        let step = self.begin(lr);
        self.update(step, 0, params, grads);
    }

    /// Starts a step at learning rate `lr`: its coefficients, for [`AdamW::update`] on every
    /// parameter once.
    pub fn begin(&mut self, lr: f32) -> Step {
        self.t += 1;
        Step {
            lr,
            bc1: 1.0 - BETA1.powi(self.t as i32),
            bc2: 1.0 - BETA2.powi(self.t as i32),
            decay: 1.0 - lr * self.weight_decay,
        }
    }

    /// Updates the parameters `at..at + params.len()` of the optimized vector with their
    /// gradients: a step's parameters may come a piece at a time, in any order.
    pub fn update(&mut self, step: Step, at: usize, params: &mut [f32], grads: &[f32]) {
        let n = params.len();
        params
            .par_chunks_mut(CHUNK)
            .zip(grads.par_chunks(CHUNK))
            .zip(
                self.m[at..at + n]
                    .par_chunks_mut(CHUNK)
                    .zip(self.v[at..at + n].par_chunks_mut(CHUNK)),
            )
            .for_each(|((p, g), (m, v))| step.apply_fast(p, g, m, v));
    }
}

/// Parameters of one task of [`AdamW::update`].
const CHUNK: usize = 1 << 14;

/// One AdamW step's coefficients, from [`AdamW::begin`].
#[derive(Debug, Clone, Copy)]
pub struct Step {
    lr: f32,
    bc1: f32,
    bc2: f32,
    decay: f32,
}

impl Step {
    /// AdamW's update of each parameter `p` from its gradient `g` and moments `m`, `v`.
    #[inline(always)]
    fn apply(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let Step {
            lr,
            bc1,
            bc2,
            decay,
        } = self;
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
            *m = BETA1 * *m + (1.0 - BETA1) * g;
            *v = BETA2 * *v + (1.0 - BETA2) * g * g;
            let update = (*m / bc1) / ((*v / bc2).sqrt() + EPS);
            *p = *p * decay - lr * update;
        }
    }

    /// [`Step::apply`] in 16-lane vectors where the CPU has AVX-512, 8-lane ones where it has
    /// AVX2: the same IEEE operations in the same order, so the same bits. Its three divisions
    /// and a square root an element made the update compute-bound at 4 lanes: over the
    /// published head's translation weight with its moments in cache, 27 ms a step against
    /// 8 ms at 16 lanes.
    fn apply_fast(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (just checked).
                return unsafe { self.apply_avx512(p, g, m, v) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (just checked).
                return unsafe { self.apply_avx2(p, g, m, v) };
            }
        }
        self.apply(p, g, m, v);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_avx2(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        self.apply(p, g, m, v);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn apply_avx512(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        self.apply(p, g, m, v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_follow_the_recipes() {
        assert_eq!(learning_rate(Schedule::Constant, 5e-4, 0.0, 0, 7, 10), 5e-4);
        assert!((learning_rate(Schedule::Cosine, 5e-5, 3e-5, 1000, 0, 30000) - 5e-8).abs() < 1e-12);
        assert!(
            (learning_rate(Schedule::Cosine, 5e-5, 3e-5, 1000, 1000, 30000) - 5e-5).abs() < 1e-9
        );
        assert!(
            (learning_rate(Schedule::Cosine, 5e-5, 3e-5, 1000, 30000, 30000) - 3e-5).abs() < 1e-9
        );
    }

    #[test]
    fn adamw_first_step_moves_by_lr_against_the_gradient_sign() {
        let mut opt = AdamW::new(2, 0.0);
        let mut p = vec![1.0, -1.0];
        opt.step(&mut p, &[0.3, -2.0], 0.1);
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] + 0.9).abs() < 1e-6);
    }

    #[test]
    fn the_vector_update_is_the_scalar_one_bit_for_bit() {
        let n = 3 * CHUNK + 37;
        let wave = |k: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * k).sin() * 3.0).collect() };
        let (p0, g) = (wave(0.37), wave(1.3));
        let mut opt = AdamW::new(n, 0.01);
        opt.m = wave(0.11);
        opt.v = wave(0.7).iter().map(|x| x * x * 1e-3).collect();
        let (mut m, mut v) = (opt.m.clone(), opt.v.clone());
        let step = opt.begin(3e-3);
        let mut p = p0.clone();
        opt.update(step, 0, &mut p, &g);
        let mut q = p0;
        for i in 0..n {
            let r = i..i + 1;
            step.apply(
                &mut q[r.clone()],
                &g[r.clone()],
                &mut m[r.clone()],
                &mut v[r],
            );
        }
        let bits = |x: &[f32]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(bits(&p) == bits(&q) && bits(&opt.m) == bits(&m) && bits(&opt.v) == bits(&v));
    }

    #[test]
    fn a_step_taken_in_pieces_is_the_whole_step() {
        let grads: Vec<f32> = (0..10).map(|i| (i as f32 * 0.7).sin()).collect();
        let (mut whole, mut pieces) = (AdamW::new(10, 0.01), AdamW::new(10, 0.01));
        let (mut p, mut q) = (vec![0.5f32; 10], vec![0.5f32; 10]);
        for _ in 0..3 {
            whole.step(&mut p, &grads, 1e-2);
            let step = pieces.begin(1e-2);
            for (at, n) in [(7, 3), (0, 4), (4, 3)] {
                pieces.update(step, at, &mut q[at..at + n], &grads[at..at + n]);
            }
        }
        assert_eq!(p, q);
        assert_eq!((whole.m, whole.v, whole.t), (pieces.m, pieces.v, pieces.t));
    }
}
