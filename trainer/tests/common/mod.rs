//! Helpers shared by the trainer's integration tests: unique temp folders and safetensors files.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use safetensors::tensor::{Dtype, TensorView};

/// A fresh, empty folder under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!(
            "actionmap-trainer-test-{name}-{}-{n}-{nanos}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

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
