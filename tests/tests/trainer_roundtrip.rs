#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! A head trained by `actionmap-trainer`, written with `write_weights`, loads in
//! `actionmap-core` and its own forward pass and decoders give the trainer's actions.

use std::path::{Path, PathBuf};

use actionmap_core::spec::HeadKind;
use actionmap_core::{Head, InputMode, LogitsMut, TopK, ABLATION};
use actionmap_trainer::data::Dataset;
use actionmap_trainer::eval::predict;
use actionmap_trainer::synthetic::Synthetic;
use actionmap_trainer::train::{fit, read_weights, write_weights, FitConfig};
use safetensors::tensor::{Dtype, TensorView};

struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let d = std::env::temp_dir().join(format!(
            "actionmap-roundtrip-{name}-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The file's bytes in a 4-byte-aligned buffer (the core borrows the payload as `&[f32]`).
fn read_aligned(path: &Path) -> Vec<u32> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(bytes.len() % 4, 0);
    bytes
        .chunks_exact(4)
        .map(|b| u32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn dataset(dir: &Dir) -> Dataset {
    let path = dir.0.join("reach.safetensors");
    Synthetic {
        episodes: 8,
        steps: 6,
        chunk: 3,
        width: 12,
        tasks: 2,
        seed: 11,
    }
    .write(&path)
    .unwrap();
    Dataset::open(&path).unwrap()
}

/// A per-slot `xyz rpy g` set made from the reaching set: each slot's feature is the
/// observation's plus a slot-dependent offset, and the rotation follows the translation.
fn dataset7(dir: &Dir) -> Dataset {
    let syn = Synthetic {
        episodes: 8,
        steps: 6,
        chunk: 3,
        width: 12,
        tasks: 2,
        seed: 12,
    };
    let a = syn.generate();
    let (n, t, h) = (a.n, syn.chunk, syn.width);
    let mut features = Vec::with_capacity(n * t * h);
    for obs in a.features.chunks_exact(h) {
        for k in 0..t {
            features.extend(
                obs.iter()
                    .enumerate()
                    .map(|(j, &v)| v + 0.1 * (((j + 3 * k) % 5) as f32)),
            );
        }
    }
    let mut actions = Vec::with_capacity(n * t * 7);
    for s in a.actions.chunks_exact(4) {
        actions.extend_from_slice(&[
            s[0],
            s[1],
            s[2],
            2.0 * s[0] - s[1],
            0.5 * s[2],
            s[1] + s[2],
            s[3],
        ]);
    }
    let bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let (fb, ab) = (bytes(&features), bytes(&actions));
    let tensors = vec![
        (
            "features",
            TensorView::new(Dtype::F32, vec![n, t, h], &fb).unwrap(),
        ),
        (
            "actions",
            TensorView::new(Dtype::F32, vec![n, t, 7], &ab).unwrap(),
        ),
    ];
    let path = dir.0.join("reach7.safetensors");
    std::fs::write(&path, safetensors::serialize(tensors, None).unwrap()).unwrap();
    Dataset::open(&path).unwrap()
}

fn roundtrip(kind: HeadKind, per_slot: bool) {
    let dir = Dir::new(&format!("{kind:?}-{per_slot}"));
    let ds = if per_slot {
        dataset7(&dir)
    } else {
        dataset(&dir)
    };
    assert_eq!(ds.per_slot, per_slot);
    let cfg = FitConfig {
        kind,
        steps: 30,
        batch: 8,
        lr: 3e-3,
        lr_end: 3e-3,
        trans_grid: [8, 8, 4],
        rot_grid: [5, 5, 5],
        hidden: 16,
        blocks: 2,
        trans_hidden: 8,
        rot_hidden: 8,
        eval_every: 0,
        quiet: true,
        ..FitConfig::default()
    };
    let fitted = fit(&ds, &cfg).unwrap();
    let path = dir.0.join("head.amap");
    write_weights(&fitted.model, &path).unwrap();

    let words = read_aligned(&path);
    let bytes: &[u8] = bytemuck::cast_slice(&words);
    let head = Head::from_bytes(bytes).unwrap();
    assert_eq!(head.spec(), &fitted.model.spec);
    assert_eq!(head.params(), &fitted.model.params[..]);
    assert_eq!(read_weights(&path).unwrap().params, fitted.model.params);

    let s = head.spec().clone();
    assert_eq!(s.rot_grid.is_some(), per_slot);
    assert_eq!(s.input == InputMode::PerSlot, per_slot);
    let (t, dim) = (s.chunk(), s.layout.dim());
    let idx: Vec<usize> = (0..ds.n).collect();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut top = TopK::<1024, 4096>::new();
    let mut features = vec![0.0; ds.feature_row_len()];
    let decoders = match kind {
        HeadKind::Heatmap => ABLATION.to_vec(),
        HeadKind::Regression => vec![s.decoder],
    };
    for d in &decoders {
        let want = predict(&fitted.model, &ds, &idx, d, 5).unwrap();
        assert_eq!(want.len(), ds.n * t * dim);
        let mut worst = 0.0f32;
        for &i in &idx {
            ds.features_of(i, &mut features);
            let got: Vec<f32> = match kind {
                HeadKind::Heatmap => {
                    let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
                    let mut lt = vec![0.0; t * nt];
                    let mut lr = vec![0.0; t * nr];
                    let mut lg = vec![0.0; t * ng];
                    head.forward(
                        &features,
                        &mut scratch,
                        LogitsMut {
                            trans: &mut lt,
                            rot: &mut lr,
                            grip: &mut lg,
                        },
                    )
                    .unwrap();
                    (0..t)
                        .flat_map(|k| {
                            s.decode_action(
                                d,
                                &lt[k * nt..][..nt],
                                &lr[k * nr..][..nr],
                                &lg[k * ng..][..ng],
                                &mut top,
                            )
                            .unwrap()
                            .as_slice()
                            .to_vec()
                        })
                        .collect()
                }
                HeadKind::Regression => {
                    let mut out = vec![0.0; t * dim];
                    head.forward_regression(&features, &mut scratch, &mut out)
                        .unwrap();
                    out.chunks_exact(dim)
                        .flat_map(|o| s.decode_regression(o).unwrap().as_slice().to_vec())
                        .collect()
                }
            };
            let w = &want[i * t * dim..][..t * dim];
            for (a, b) in got.iter().zip(w) {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(
            worst <= 1e-5,
            "{kind:?} {d}: core and trainer differ by {worst:e}"
        );
    }
}

#[test]
fn heatmap_head_roundtrips_through_the_core() {
    roundtrip(HeadKind::Heatmap, false);
}

#[test]
fn regression_head_roundtrips_through_the_core() {
    roundtrip(HeadKind::Regression, false);
}

#[test]
fn per_slot_rotation_heads_roundtrip_through_the_core() {
    roundtrip(HeadKind::Heatmap, true);
    roundtrip(HeadKind::Regression, true);
}
