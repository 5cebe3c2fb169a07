#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! A head trained by `actionmap-trainer`, written as a weights file, loads in
//! `actionmap-core` and its own forward pass and decoders give the trainer's actions.

use actionmap_core::spec::HeadKind;
use actionmap_core::{Head, InputMode, TopK, ABLATION};
use actionmap_host::synthetic::Synthetic;
use actionmap_host::{AlignedBytes, Dataset};
use actionmap_trainer::eval::predict;
use actionmap_trainer::model::Model;
use actionmap_trainer::{fit, FitConfig};
use safetensors::tensor::{Dtype, TensorView};
use tempfile::TempDir;

fn dataset(dir: &TempDir) -> Dataset {
    let path = dir.path().join("reach.safetensors");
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
fn dataset7(dir: &TempDir) -> Dataset {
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
    let path = dir.path().join("reach7.safetensors");
    std::fs::write(&path, safetensors::serialize(tensors, None).unwrap()).unwrap();
    Dataset::open(&path).unwrap()
}

fn roundtrip(kind: HeadKind, per_slot: bool) {
    let dir = tempfile::tempdir().unwrap();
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
    let path = dir.path().join("head.amap");
    fitted.model.write(&path).unwrap();

    let bytes = AlignedBytes::read(&path).unwrap();
    let head = Head::from_bytes(&bytes).unwrap();
    assert_eq!(head.spec(), &fitted.model.spec);
    assert_eq!(head.params(), &fitted.model.params[..]);
    assert_eq!(Model::read(&path).unwrap().params, fitted.model.params);

    let s = head.spec().clone();
    assert_eq!(s.rot_grid.is_some(), per_slot);
    assert_eq!(s.input == InputMode::PerSlot, per_slot);
    let (t, dim) = (s.chunk(), s.layout.dim());
    let idx: Vec<usize> = (0..ds.n).collect();
    let _scratch = vec![0.0; s.scratch_len()];
    let _top = TopK::<1024, 4096>::new();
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
            let got = actionmap_host::reference::actions(&head, &features, d).unwrap();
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
