//! The budget rule (`--patience`): it stops once validation stops improving, keeps the best
//! step's weights, resumes from a checkpoint to the same stop and weights, and `--save-at`
//! snapshots are the weights of shorter runs.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use actionmap_host::synthetic::Synthetic;
use actionmap_host::Dataset;
use actionmap_trainer::checkpoint::snapshot_path;
use actionmap_trainer::model::Model;
use actionmap_trainer::stopping::Metric;
use actionmap_trainer::{fit, FitConfig, TrainError};
use tempfile::TempDir;

const CAP: usize = 600;

fn config(steps: usize, patience: usize) -> FitConfig {
    FitConfig {
        steps,
        batch: 4,
        lr: 3e-3,
        lr_end: 3e-3,
        hidden: 16,
        blocks: 1,
        trans_hidden: 8,
        rot_hidden: 8,
        trans_grid: [8, 8, 4],
        eval_every: 4,
        val_fraction: 0.3,
        patience,
        metric: Metric::Mae,
        quiet: true,
        ..FitConfig::default()
    }
}

fn data(dir: &TempDir) -> Dataset {
    let path = dir.path().join("reach.safetensors");
    // Few training episodes: the validation error bottoms out and rises well before CAP.
    Synthetic {
        episodes: 10,
        steps: 5,
        chunk: 4,
        width: 8,
        tasks: 2,
        seed: 11,
    }
    .write(&path)
    .unwrap();
    Dataset::open(&path).unwrap()
}

#[test]
fn patience_stops_early_keeps_the_best_weights_and_resumes_to_the_same_stop() {
    let dir = tempfile::tempdir().unwrap();
    let ds = data(&dir);
    let straight = fit(&ds, &config(CAP, 3)).unwrap();
    let best = straight.stopping.best_validation().unwrap();
    assert!(straight.stopping.stopped, "{}", straight.reason);
    assert!(straight.steps < CAP, "ran all {CAP} steps");
    assert_eq!(straight.kept_step, best.step);
    assert_eq!(
        straight.steps,
        best.step + 3 * 4,
        "stops 3 validations after the best"
    );
    assert!(
        straight.reason.contains(&format!("step {}", best.step)),
        "{}",
        straight.reason
    );

    // The kept weights are those of the best step: a run of exactly that many steps ends there.
    let short = fit(&ds, &config(best.step, 0)).unwrap();
    assert_eq!(straight.model.params, short.model.params);
    assert_ne!(
        straight.model.params,
        fit(&ds, &config(straight.steps, 0)).unwrap().model.params
    );

    // Interrupted after the best step but before the stop: the checkpoint carries the rule.
    let ckpt = dir.path().join("head.amap.ckpt");
    let at = best.step + 4;
    let first = FitConfig {
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: at,
        ..config(at, 3)
    };
    fit(&ds, &first).unwrap();
    let resumed = fit(
        &ds,
        &FitConfig {
            checkpoint: Some(ckpt),
            checkpoint_every: at,
            resume: true,
            ..config(CAP, 3)
        },
    )
    .unwrap();
    assert_eq!(resumed.steps, straight.steps);
    assert_eq!(resumed.kept_step, straight.kept_step);
    assert_eq!(resumed.stopping, straight.stopping);
    assert_eq!(resumed.curve, straight.curve);
    assert_eq!(resumed.model.params, straight.model.params);
}

#[test]
fn snapshots_are_the_weights_of_shorter_runs_and_must_be_validation_steps() {
    let dir = tempfile::tempdir().unwrap();
    let ds = data(&dir);
    let head = dir.path().join("head.amap");
    let long = fit(
        &ds,
        &FitConfig {
            save_at: vec![8, 20],
            snapshot: Some(head.clone()),
            ..config(24, 0)
        },
    )
    .unwrap();
    assert_eq!(
        long.snapshots,
        vec![(8, snapshot_path(&head, 8)), (20, snapshot_path(&head, 20))]
    );
    assert_eq!(snapshot_path(&head, 8), dir.path().join("head.step8.amap"));
    let snap = Model::read(&snapshot_path(&head, 8)).unwrap();
    assert_eq!(snap.params, fit(&ds, &config(8, 0)).unwrap().model.params);

    let err = fit(
        &ds,
        &FitConfig {
            save_at: vec![10],
            snapshot: Some(head),
            ..config(24, 0)
        },
    )
    .map(|_| ())
    .unwrap_err();
    assert!(matches!(err, TrainError::Config(_)));
    assert!(err.to_string().contains("--save-at step 10"), "{err}");
}
