//! Helpers shared by the trainer's integration tests: safetensors files to write, a tiny head's
//! configuration.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::Path;

use actionmap_host::synthetic::Synthetic;
use actionmap_trainer::FitConfig;
use safetensors::tensor::{Dtype, TensorView};

/// One tensor to write: name, dtype, shape, little-endian bytes.
pub struct T {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

pub fn f32s(name: &str, shape: &[usize], v: &[f32]) -> T {
    assert_eq!(shape.iter().product::<usize>(), v.len(), "{name}");
    T {
        name: name.into(),
        dtype: Dtype::F32,
        shape: shape.to_vec(),
        bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

pub fn f64s(name: &str, shape: &[usize], v: &[f64]) -> T {
    T {
        name: name.into(),
        dtype: Dtype::F64,
        shape: shape.to_vec(),
        bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

pub fn i64s(name: &str, v: &[i64]) -> T {
    T {
        name: name.into(),
        dtype: Dtype::I64,
        shape: vec![v.len()],
        bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

pub fn i32s(name: &str, shape: &[usize], v: &[i32]) -> T {
    T {
        name: name.into(),
        dtype: Dtype::I32,
        shape: shape.to_vec(),
        bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

/// Writes `tensors` (and `meta`) as a safetensors file at `path`.
pub fn write(path: &Path, tensors: &[T], meta: &[(&str, &str)]) {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|t| {
            (
                t.name.clone(),
                TensorView::new(t.dtype, t.shape.clone(), &t.bytes).unwrap(),
            )
        })
        .collect();
    let meta: HashMap<String, String> = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let bytes =
        safetensors::serialize(views, if meta.is_empty() { None } else { Some(meta) }).unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// Deterministic values in roughly [-1, 1].
pub fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = actionmap_core::synth::Rng::new(seed);
    (0..n).map(|_| rng.range(-1.0, 1.0)).collect()
}

/// q01 / q99 per dimension of `layout` for the tests' small heads (the gripper's entry identity).
pub fn test_norm(
    layout: actionmap_core::ActionLayout,
) -> heapless::Vec<actionmap_core::AxisNorm, 7> {
    let stats = [
        (-0.4, 0.6),
        (-1.0, 0.5),
        (0.0, 2.0),
        (-0.2, 0.3),
        (-0.5, 0.1),
        (-0.3, 0.3),
        (-1.0, 1.0),
    ];
    let mut norm: heapless::Vec<actionmap_core::AxisNorm, 7> = stats
        .iter()
        .take(layout.dim())
        .map(|&(a, b)| actionmap_core::AxisNorm::new(a, b).unwrap())
        .collect();
    if let Some(g) = layout.grip() {
        norm[g] = actionmap_core::AxisNorm::IDENTITY;
    }
    norm
}

/// A builder for the small test heads: `kind` over `layout` with [`test_norm`] stats and, with
/// rotation, a periodic rotation grid of `rot` bins per axis.
pub fn test_builder(
    kind: actionmap_core::HeadKind,
    layout: actionmap_core::ActionLayout,
    rot: usize,
) -> actionmap_core::HeadSpecBuilder {
    use actionmap_core::{Axis, Grid3, HeadSpec};
    let b = HeadSpec::builder(kind, layout).norm(test_norm(layout));
    match layout.rot() {
        Some(_) => {
            let axis = Axis::new(-1.0, 1.0, 1).unwrap().periodic(true);
            b.rot_grid(Grid3::cube(axis, [rot; 3]).unwrap())
        }
        None => b,
    }
}

/// A tiny head's configuration for `steps` steps, validating every 2, no progress bar.
pub fn tiny_config(steps: usize) -> FitConfig {
    FitConfig {
        steps,
        batch: 8,
        hidden: 16,
        blocks: 1,
        trans_hidden: 8,
        rot_hidden: 8,
        trans_grid: [8, 8, 4],
        eval_every: 2,
        quiet: true,
        ..FitConfig::default()
    }
}

/// A small synthetic reaching set: 8 episodes of 6 steps, chunks of 4, 8 features, 2 tasks.
pub const SMALL_REACH: Synthetic = Synthetic {
    episodes: 8,
    steps: 6,
    chunk: 4,
    width: 8,
    tasks: 2,
    seed: 3,
};
