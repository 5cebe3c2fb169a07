//! `features_file`: arbitrary bytes as a features file (safetensors header, shapes, dtypes,
//! metadata, values) through [`Dataset::open`], then the statistics and spec a fit derives.
//!
//! Opening must never panic; what opens holds finite features and actions of the shapes it
//! reports, its q01 / q99 are exactly those of a full sort, and a head spec built on it is valid.

use std::path::PathBuf;
use std::sync::OnceLock;

use actionmap_core::norm::quantile_sorted;
use actionmap_host::Dataset;
use actionmap_trainer::spec::{build_spec, quantile_stats};
use actionmap_trainer::FitConfig;

/// Where this process writes each input (the loader maps a file).
fn scratch_path() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        std::env::temp_dir().join(format!(
            "actionmap-fuzz-features-{}.safetensors",
            std::process::id()
        ))
    })
}

/// See the module documentation.
pub fn features_file(data: &[u8]) {
    let path = scratch_path();
    if std::fs::write(path, data).is_err() {
        return;
    }
    let Ok(ds) = Dataset::open(path) else {
        return;
    };
    assert!(
        ds.n > 0 && ds.t > 0 && ds.d > 0 && ds.h > 0,
        "empty dimensions accepted"
    );
    assert_eq!(ds.task.len(), ds.n);
    assert_eq!(ds.episode.len(), ds.n);
    let mut row = vec![0.0; ds.feature_row_len()];
    for i in 0..ds.n {
        ds.features_of(i, &mut row);
        assert!(
            row.iter().all(|v| v.is_finite()),
            "sample {i}: non-finite features"
        );
        let a = ds.actions_of(i);
        assert_eq!(a.len(), ds.t * ds.d);
        assert!(
            a.iter().all(|v| v.is_finite()),
            "sample {i}: non-finite actions"
        );
    }
    let all: Vec<usize> = (0..ds.n).collect();
    let Ok(stats) = quantile_stats(&ds, &all) else {
        return;
    };
    for (d, norm) in stats.iter().enumerate() {
        let mut col: Vec<f32> = (0..ds.n)
            .flat_map(|i| ds.actions_of(i))
            .skip(d)
            .step_by(ds.d)
            .collect();
        col.sort_by(f32::total_cmp);
        let q01 = quantile_sorted(&col, 0.01).unwrap_or(-1.0);
        let q99 = quantile_sorted(&col, 0.99).unwrap_or(1.0);
        assert_eq!(
            (norm.q01.to_bits(), norm.q99.to_bits()),
            (q01.to_bits(), q99.to_bits()),
            "dimension {d}: quantiles differ from a full sort"
        );
    }
    let cfg = FitConfig {
        trans_grid: [4, 4, 2],
        rot_grid: [2, 2, 2],
        hidden: 8,
        blocks: 1,
        trans_hidden: 4,
        rot_hidden: 4,
        ..FitConfig::default()
    };
    if let Ok(spec) = build_spec(&ds, &cfg, &all) {
        spec.validate()
            .unwrap_or_else(|e| panic!("build_spec gave an invalid spec: {e}"));
    }
}
