//! `--standardize`: the head standardizes its own features with the training split's mean and
//! std, fixed during training, so a fit on raw features is the fit on standardized ones, and a
//! resumed fit ends where an uninterrupted one does.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod common;

use actionmap_core::spec::{Kind, Param};
use actionmap_core::Head;
use actionmap_host::Dataset;
use actionmap_trainer::spec::feature_stats;
use actionmap_trainer::split::split;
use actionmap_trainer::{fit, FitConfig};
use common::{f32s, i64s, tiny_config, write, SMALL_REACH};

fn config(steps: usize, standardize: bool) -> FitConfig {
    FitConfig {
        standardize,
        ..tiny_config(steps)
    }
}

#[test]
fn a_standardizing_fit_on_raw_features_is_the_plain_fit_on_standardized_ones() {
    let dir = tempfile::tempdir().unwrap();
    let a = SMALL_REACH.generate();
    // Raw features far from unit scale: offsets and scales per dimension, one constant column.
    let h = SMALL_REACH.width;
    let raw: Vec<f32> = a
        .features
        .iter()
        .enumerate()
        .map(|(i, &v)| match i % h {
            7 => 2.5,
            j => 40.0 * j as f32 + v * (1.0 + j as f32),
        })
        .collect();
    let file = |name: &str, features: &[f32]| {
        let path = dir.path().join(name);
        let t = [
            f32s("features", &[a.n, h], features),
            f32s("actions", &[a.n, SMALL_REACH.chunk, 4], &a.actions),
            i64s("task", &a.task),
            i64s("episode", &a.episode),
        ];
        write(&path, &t, &[("layout", "xyz g")]);
        Dataset::open(&path).unwrap()
    };
    let raw_ds = file("raw.safetensors", &raw);
    let cfg = config(6, true);
    let fitted = fit(&raw_ds, &cfg).unwrap();
    let spec = &fitted.model.spec;
    assert!(spec.input_norm);
    let fixed = spec.fixed_params();
    assert_eq!(fixed, 2 * h);

    // The stats are the training split's, and training left them alone.
    let sp = split(
        &raw_ds.task,
        &raw_ds.episode,
        cfg.val_fraction,
        1.0,
        cfg.seed,
    );
    let (scale, shift) = feature_stats(&raw_ds, &sp.train);
    let head = Head::new(spec.clone(), &fitted.model.params).unwrap();
    assert_eq!(head.tensor(Param::InputNorm, Kind::Weight), &scale[..]);
    assert_eq!(head.tensor(Param::InputNorm, Kind::Bias), &shift[..]);
    assert_eq!(
        (scale[7], shift[7]),
        (1.0, -2.5),
        "a constant column is only centred"
    );
    // Standardized training features have mean 0 and std 1 per varying dimension.
    let mut row = vec![0.0f32; h];
    let (mut m, mut q) = (vec![0.0f64; h], vec![0.0f64; h]);
    for &i in &sp.train {
        raw_ds.features_of(i, &mut row);
        head.standardize(&mut row);
        for j in 0..h {
            m[j] += f64::from(row[j]);
            q[j] += f64::from(row[j]).powi(2);
        }
    }
    let n = sp.train.len() as f64;
    for j in 0..7 {
        let mean = m[j] / n;
        assert!(mean.abs() < 1e-4, "dim {j}: mean {mean}");
        assert!((q[j] / n - mean * mean - 1.0).abs() < 1e-3, "dim {j}");
    }

    // The same affine applied to the file instead: the plain fit trains the same weights.
    let standardized: Vec<f32> = raw
        .chunks_exact(h)
        .flat_map(|r| {
            let mut r = r.to_vec();
            head.standardize(&mut r);
            r
        })
        .collect();
    let std_ds = file("standardized.safetensors", &standardized);
    let plain = fit(&std_ds, &config(6, false)).unwrap();
    assert!(!plain.model.spec.input_norm);
    assert_eq!(&fitted.model.params[fixed..], &plain.model.params[..]);
    assert_eq!(fitted.curve, plain.curve);
}

#[test]
fn a_standardizing_fit_resumes_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("reach.safetensors");
    SMALL_REACH.write(&data).unwrap();
    let ds = Dataset::open(&data).unwrap();
    let straight = fit(&ds, &config(6, true)).unwrap();
    let ckpt = dir.path().join("head.amap.ckpt");
    let part = |steps, resume| FitConfig {
        checkpoint: Some(ckpt.clone()),
        checkpoint_every: 3,
        resume,
        ..config(steps, true)
    };
    fit(&ds, &part(3, false)).unwrap();
    let resumed = fit(&ds, &part(6, true)).unwrap();
    assert_eq!(resumed.model.params, straight.model.params);
    assert_eq!(resumed.curve, straight.curve);
}
