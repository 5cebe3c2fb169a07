//! Checkpoints: an interrupted fit resumed from its checkpoint ends exactly where an
//! uninterrupted one does, and a checkpoint of another run is refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{tiny_config, SMALL_REACH};

use actionmap_host::synthetic::Synthetic;
use actionmap_host::Dataset;
use actionmap_trainer::{fit, FitConfig, TrainError};

#[test]
fn resuming_from_a_checkpoint_reproduces_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("reach.safetensors");
    SMALL_REACH.write(&data).unwrap();
    let ds = Dataset::open(&data).unwrap();

    let straight = fit(&ds, &tiny_config(6)).unwrap();

    let ckpt = dir.path().join("head.amap.ckpt");
    let first = FitConfig {
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: 3,
        ..tiny_config(3)
    };
    fit(&ds, &first).unwrap();
    assert!(ckpt.exists());
    let second = FitConfig {
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: 3,
        resume: true,
        ..tiny_config(6)
    };
    let resumed = fit(&ds, &second).unwrap();

    assert_eq!(resumed.curve, straight.curve);
    assert_eq!(resumed.model.params, straight.model.params);
    assert_eq!(resumed.curve.len(), 6);
}

#[test]
fn a_checkpoint_of_another_head_is_refused_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("reach.safetensors");
    Synthetic {
        episodes: 6,
        steps: 4,
        chunk: 4,
        width: 8,
        tasks: 2,
        seed: 5,
    }
    .write(&data)
    .unwrap();
    let ds = Dataset::open(&data).unwrap();
    let ckpt = dir.path().join("head.amap.ckpt");
    fit(
        &ds,
        &FitConfig {
            checkpoint: Some(ckpt.clone()),
            checkpoint_every: 1,
            ..tiny_config(2)
        },
    )
    .unwrap();
    let other = FitConfig {
        hidden: 24,
        checkpoint: Some(ckpt.clone()),
        resume: true,
        ..tiny_config(4)
    };
    let err = fit(&ds, &other).map(|_| ()).unwrap_err();
    assert!(matches!(err, TrainError::Config(_)));
    assert!(
        err.to_string()
            .contains("checkpoint was written for another head"),
        "{err}"
    );
    // A corrupt checkpoint is a clear error too, not a panic.
    std::fs::write(&ckpt, b"not a checkpoint").unwrap();
    let err = fit(
        &ds,
        &FitConfig {
            checkpoint: Some(ckpt),
            resume: true,
            ..tiny_config(4)
        },
    )
    .map(|_| ())
    .unwrap_err();
    assert!(err.to_string().contains("checkpoint"), "{err}");
}
