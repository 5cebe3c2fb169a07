//! A generated dataset: a reaching task whose actions are a known, learnable function of the
//! features, written in the features schema, for tests that need a task with a right answer;
//! every value is a deterministic function of the seed.
//!
//! Each episode draws a goal `g` in a box and a start `p`; each step's observation feature is a
//! fixed random projection of `(p, g, g - p)` plus noise, and the action chunk holds the next
//! `T` actions of the [`expert`]: clipped proportional steps toward the goal, with the gripper
//! closing near it. The firmware simulator plays the same expert against its plant.
//!
//! ```
//! use actionmap_host::synthetic::{expert, EXPERT_STEP};
//! let (step, close) = expert([0.0; 3], [1.0, 0.1, 0.0]);
//! assert_eq!(step, [EXPERT_STEP, 0.025, 0.0]);
//! assert!(!close);
//! ```

use std::path::Path;

use actionmap_core::synth::Rng;

use crate::features::DataError;
use crate::tensors::{self, Tensor};

/// Largest step of the expert per axis.
pub const EXPERT_STEP: f32 = 0.05;
/// The expert's proportional gain toward the goal.
pub const EXPERT_GAIN: f32 = 0.25;
/// The expert closes the gripper within this distance of the goal.
pub const CLOSE_DISTANCE: f32 = 0.08;

/// The expert's action at `p` toward `goal`: the clipped proportional step and whether the
/// gripper closes.
pub fn expert(p: [f32; 3], goal: [f32; 3]) -> ([f32; 3], bool) {
    let step =
        std::array::from_fn(|i| (EXPERT_GAIN * (goal[i] - p[i])).clamp(-EXPERT_STEP, EXPERT_STEP));
    let dist = (0..3).map(|i| (goal[i] - p[i]).powi(2)).sum::<f32>().sqrt();
    (step, dist < CLOSE_DISTANCE)
}

/// Shape of the generated set.
#[derive(Debug, Clone, Copy)]
pub struct Synthetic {
    /// Episodes.
    pub episodes: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Chunk length.
    pub chunk: usize,
    /// Feature width.
    pub width: usize,
    /// Tasks (goal boxes).
    pub tasks: usize,
    /// Seed.
    pub seed: u64,
}

impl Default for Synthetic {
    fn default() -> Self {
        Synthetic {
            episodes: 60,
            steps: 40,
            chunk: 8,
            width: 32,
            tasks: 3,
            seed: 7,
        }
    }
}

/// Features `[N, H]`, actions `[N, T, 4]`, task `[N]`, episode `[N]`.
pub struct Arrays {
    /// Per-observation features.
    pub features: Vec<f32>,
    /// Action chunks, `xyz g`.
    pub actions: Vec<f32>,
    /// Task ids.
    pub task: Vec<i64>,
    /// Episode ids.
    pub episode: Vec<i64>,
    /// Samples.
    pub n: usize,
}

impl Synthetic {
    /// Generates the arrays.
    pub fn generate(&self) -> Arrays {
        let mut rng = Rng::new(self.seed);
        let proj: Vec<f32> = (0..self.width * 9).map(|_| rng.normal() / 3.0).collect();
        let (mut features, mut actions, mut task, mut episode) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for e in 0..self.episodes {
            let t = e % self.tasks;
            let center = [0.3 * t as f32 - 0.3, 0.1, 0.0];
            let goal: [f32; 3] = std::array::from_fn(|i| center[i] + rng.range(-0.15, 0.15));
            let mut p: [f32; 3] = std::array::from_fn(|_| rng.range(-0.5, 0.5));
            let mut path = Vec::new();
            for _ in 0..self.steps + self.chunk {
                let (step, close) = expert(p, goal);
                path.push((
                    p,
                    [step[0], step[1], step[2], if close { 1.0 } else { -1.0 }],
                ));
                for i in 0..3 {
                    p[i] += step[i] + 0.002 * rng.normal();
                }
            }
            for s in 0..self.steps {
                let (pos, _) = &path[s];
                let x: Vec<f32> = pos
                    .iter()
                    .chain(goal.iter())
                    .copied()
                    .chain((0..3).map(|i| goal[i] - pos[i]))
                    .collect();
                for r in 0..self.width {
                    let v: f32 = (0..9).map(|j| proj[r * 9 + j] * x[j]).sum();
                    features.push(v + 0.01 * rng.normal());
                }
                for k in 0..self.chunk {
                    actions.extend_from_slice(&path[s + k].1);
                }
                task.push(t as i64);
                episode.push(e as i64);
            }
        }
        let n = task.len();
        Arrays {
            features,
            actions,
            task,
            episode,
            n,
        }
    }

    /// Writes the set as a features file.
    pub fn write(&self, path: &Path) -> Result<(), DataError> {
        let a = self.generate();
        let tensors = [
            Tensor::f32("features", &[a.n, self.width], &a.features),
            Tensor::f32("actions", &[a.n, self.chunk, 4], &a.actions),
            Tensor::i64("task", &[a.n], &a.task),
            Tensor::i64("episode", &[a.n], &a.episode),
        ];
        tensors::write(path, &tensors, &[("layout", "xyz g")])
    }
}
