//! Both heads learn the generated reaching task: the validation error in robot units ends well
//! below the trivial predictor's; and a fit is a deterministic function of its seed.

mod common;

use actionmap_core::spec::HeadKind;
use actionmap_host::synthetic::Synthetic;
use actionmap_host::Dataset;
use actionmap_trainer::bf16::Precision;
use actionmap_trainer::eval::{evaluate, predict};
use actionmap_trainer::{fit, FitConfig};
use tempfile::TempDir;

fn dataset(dir: &TempDir) -> Dataset {
    let path = dir.path().join("reach.safetensors");
    Synthetic {
        episodes: 32,
        steps: 12,
        chunk: 4,
        width: 16,
        tasks: 2,
        seed: 3,
    }
    .write(&path)
    .unwrap();
    Dataset::open(&path).unwrap()
}

fn config(kind: HeadKind, steps: usize) -> FitConfig {
    FitConfig {
        kind,
        steps,
        batch: 16,
        lr: 3e-3,
        lr_end: 3e-3,
        trans_grid: [8, 8, 8],
        sigma: 0.2,
        hidden: 32,
        blocks: 1,
        trans_hidden: 32,
        rot_hidden: 8,
        val_fraction: 0.25,
        seed: 5,
        eval_every: 0,
        quiet: true,
        ..FitConfig::default()
    }
}

/// Mean absolute error over the translation dimensions of always predicting the training mean.
fn trivial_mae(ds: &Dataset, train: &[usize], val: &[usize]) -> f64 {
    let mut mean = [0.0f64; 3];
    let mut count = 0.0;
    for &i in train {
        for a in ds.actions_of(i).chunks_exact(ds.d) {
            for k in 0..3 {
                mean[k] += f64::from(a[k]);
            }
            count += 1.0;
        }
    }
    mean.iter_mut().for_each(|m| *m /= count);
    let (mut err, mut n) = (0.0, 0.0);
    for &i in val {
        for a in ds.actions_of(i).chunks_exact(ds.d) {
            for k in 0..3 {
                err += (f64::from(a[k]) - mean[k]).abs();
            }
            n += 3.0;
        }
    }
    err / n
}

fn learns(kind: HeadKind) {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir);
    let fitted = fit(&ds, &config(kind, 500)).unwrap();
    let sp = &fitted.split;
    assert!(!sp.val.is_empty() && !sp.train.is_empty());
    let report = evaluate(&fitted.model, &ds, &sp.val, 64).unwrap();
    let trans: f64 = report.mae[..3].iter().sum::<f64>() / 3.0;
    let trivial = trivial_mae(&ds, &sp.train, &sp.val);
    eprintln!(
        "{kind:?}: validation MAE {trans:.5}, trivial {trivial:.5}, gripper accuracy {:?}, loss {:.4} -> {:.4}",
        report.gripper_accuracy,
        fitted.curve[0].train,
        fitted.curve.last().unwrap().train
    );
    assert!(
        trans < 0.5 * trivial,
        "{kind:?}: validation MAE {trans:.5} vs trivial {trivial:.5} ({:?})",
        report.mae
    );
    // The report's default row is `predict` with the head's decoder.
    let pred = predict(&fitted.model, &ds, &sp.val, &fitted.model.spec.decoder, 7).unwrap();
    let truth: Vec<f32> = sp.val.iter().flat_map(|&i| ds.actions_of(i)).collect();
    assert_eq!(pred.len(), truth.len());
    let mae0 = pred
        .chunks_exact(4)
        .zip(truth.chunks_exact(4))
        .map(|(p, t)| f64::from((p[0] - t[0]).abs()))
        .sum::<f64>()
        / (pred.len() / 4) as f64;
    assert!(
        (mae0 - report.mae[0]).abs() < 1e-6,
        "{mae0} vs {}",
        report.mae[0]
    );
    // The gripper closes near the goal: better than always predicting the majority label.
    let closed = truth.chunks_exact(4).filter(|a| a[3] > 0.0).count() as f64;
    let majority = closed.max(truth.len() as f64 / 4.0 - closed) / (truth.len() / 4) as f64;
    let acc = report.gripper_accuracy.unwrap();
    assert!(
        acc >= majority,
        "gripper accuracy {acc} vs majority {majority}"
    );
    // Training reduced the loss.
    let (first, last) = (&fitted.curve[0], fitted.curve.last().unwrap());
    assert!(last.train < 0.7 * first.train, "{first:?} -> {last:?}");
    assert!(last.val.is_some());
    match kind {
        HeadKind::Heatmap => assert_eq!(report.decoders.len(), actionmap_core::ABLATION.len()),
        HeadKind::Regression => assert_eq!(report.decoders.len(), 1),
    }
}

#[test]
fn heatmap_head_learns() {
    learns(HeadKind::Heatmap);
}

#[test]
fn regression_head_learns() {
    learns(HeadKind::Regression);
}

#[test]
fn same_seed_same_curve() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir);
    for kind in [HeadKind::Heatmap, HeadKind::Regression] {
        let cfg = FitConfig {
            eval_every: 4,
            ..config(kind, 12)
        };
        let a = fit(&ds, &cfg).unwrap();
        let b = fit(&ds, &cfg).unwrap();
        assert_eq!(a.curve.len(), 12);
        let bits = |c: &[actionmap_trainer::CurvePoint]| -> Vec<(usize, u64, Option<u64>)> {
            c.iter()
                .map(|p| (p.step, p.train.to_bits(), p.val.map(f64::to_bits)))
                .collect()
        };
        assert_eq!(bits(&a.curve), bits(&b.curve), "{kind:?}");
        assert_eq!(a.split, b.split);
        assert!(
            a.model.params == b.model.params,
            "{kind:?}: parameters differ"
        );
        assert_eq!(a.curve.iter().filter(|p| p.val.is_some()).count(), 3);
        // Another seed is another run.
        let c = fit(
            &ds,
            &FitConfig {
                seed: 6,
                ..cfg.clone()
            },
        )
        .unwrap();
        assert_ne!(bits(&a.curve), bits(&c.curve));
    }
}

/// `--precision bf16` follows f32's loss curve from the same seed: the training losses of
/// every stretch of 50 steps and every validation within 5 % of f32's, and the head learns as
/// well; its products are bf16's (the curves are not f32's bits).
#[test]
fn bf16_products_follow_the_f32_curve() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir);
    for kind in [HeadKind::Heatmap, HeadKind::Regression] {
        let cfg = FitConfig {
            eval_every: 50,
            ..config(kind, 300)
        };
        let f32_fit = fit(&ds, &cfg).unwrap();
        let bf16_fit = fit(
            &ds,
            &FitConfig {
                precision: Precision::Bf16,
                ..cfg.clone()
            },
        )
        .unwrap();
        let (a, b) = (&f32_fit.curve, &bf16_fit.curve);
        assert_eq!(a.len(), b.len());
        assert!(
            a.iter().zip(b).any(|(p, q)| p.train != q.train),
            "{kind:?}: bf16 trained f32's bits"
        );
        for (pa, pb) in a.chunks(50).zip(b.chunks(50)) {
            let mean = |c: &[actionmap_trainer::CurvePoint]| {
                c.iter().map(|p| p.train).sum::<f64>() / c.len() as f64
            };
            let (ma, mb) = (mean(pa), mean(pb));
            assert!(
                (mb - ma).abs() <= 0.05 * ma,
                "{kind:?}: steps {}..: {ma} (f32) vs {mb} (bf16)",
                pa[0].step
            );
        }
        for (pa, pb) in a.iter().zip(b).filter(|(p, _)| p.val.is_some()) {
            let (va, vb) = (pa.val.unwrap(), pb.val.unwrap());
            assert!(
                (vb - va).abs() <= 0.05 * va,
                "{kind:?}: validation at {}: {va} vs {vb}",
                pa.step
            );
        }
        // Evaluated as the weights file serves them: f32 products.
        let mae = |m: &actionmap_trainer::model::Model| {
            let mut m = m.clone();
            m.precision = Precision::F32;
            let r = evaluate(&m, &ds, &f32_fit.split.val, 64).unwrap();
            r.mae[..3].iter().sum::<f64>() / 3.0
        };
        let (ea, eb) = (mae(&f32_fit.model), mae(&bf16_fit.model));
        eprintln!("{kind:?}: validation MAE f32 {ea:.5}, bf16 {eb:.5}");
        assert!(eb <= 1.1 * ea + 1e-3, "{kind:?}: bf16 MAE {eb} vs f32 {ea}");
    }
}
