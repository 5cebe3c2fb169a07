//! A generated dataset: a reaching task whose actions are a known, learnable function of the
//! features, written in the features schema, for tests that need a task with a right answer;
//! every value is a deterministic function of the seed.
//!
//! Each episode draws a goal `g` in a box and a start `p`; each step's observation feature is a
//! fixed random projection of `(p, g, g - p)` plus noise, and the action chunk holds the next
//! `T` clipped proportional steps toward the goal, with the gripper closing near it.

use std::collections::HashMap;
use std::path::Path;

use actionmap_core::synth::Rng;
use safetensors::tensor::{Dtype, TensorView};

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
            let goal: Vec<f32> = center.iter().map(|c| c + rng.range(-0.15, 0.15)).collect();
            let mut p: Vec<f32> = (0..3).map(|_| rng.range(-0.5, 0.5)).collect();
            let mut path = Vec::new();
            for _ in 0..self.steps + self.chunk {
                let step: Vec<f32> = (0..3)
                    .map(|i| (0.25 * (goal[i] - p[i])).clamp(-0.05, 0.05))
                    .collect();
                let dist: f32 = (0..3).map(|i| (goal[i] - p[i]).powi(2)).sum::<f32>().sqrt();
                path.push((
                    p.clone(),
                    [
                        step[0],
                        step[1],
                        step[2],
                        if dist < 0.08 { 1.0 } else { -1.0 },
                    ],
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
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let a = self.generate();
        let f = bytemuck::cast_slice::<f32, u8>(&a.features);
        let ac = bytemuck::cast_slice::<f32, u8>(&a.actions);
        let tk = bytemuck::cast_slice::<i64, u8>(&a.task);
        let ep = bytemuck::cast_slice::<i64, u8>(&a.episode);
        let err = |e: safetensors::SafeTensorError| std::io::Error::other(e.to_string());
        let tensors = vec![
            (
                "features",
                TensorView::new(Dtype::F32, vec![a.n, self.width], f).map_err(err)?,
            ),
            (
                "actions",
                TensorView::new(Dtype::F32, vec![a.n, self.chunk, 4], ac).map_err(err)?,
            ),
            (
                "task",
                TensorView::new(Dtype::I64, vec![a.n], tk).map_err(err)?,
            ),
            (
                "episode",
                TensorView::new(Dtype::I64, vec![a.n], ep).map_err(err)?,
            ),
        ];
        let meta: HashMap<String, String> = [("layout".to_string(), "xyz g".to_string())].into();
        let bytes = safetensors::serialize(tensors, Some(meta)).map_err(err)?;
        crate::io::write_atomic(path, &bytes)
    }
}
