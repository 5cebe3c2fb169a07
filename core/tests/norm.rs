#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of quantile normalization, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::norm::quantile_sorted;
use actionmap_core::{AxisNorm, Error};
use common::*;

#[test]
fn axis_norm_normalize_clamp_denormalize() {
    let n = AxisNorm::new(-0.5, 1.5).unwrap();
    // u = 2 (a - q01) / (q99 - q01) - 1
    close(n.normalize(-0.5), -1.0, 1e-7);
    close(n.normalize(1.5), 1.0, 1e-7);
    close(n.normalize(0.0), -0.5, 1e-7); // 2 * 0.5 / 2 - 1
    close(n.normalize(3.5), 3.0, 1e-6); // 2 * 4 / 2 - 1, not clamped
                                        // Clamped to [-1 - pad, 1 + pad].
    close(n.normalize_clamped(3.5, 0.2), 1.2, 1e-7);
    close(n.normalize_clamped(-9.0, 0.0), -1.0, 1e-7);
    close(n.normalize_clamped(0.0, 0.2), -0.5, 1e-7);
    // a = 0.5 (u + 1)(q99 - q01) + q01
    close(n.denormalize(-1.0), -0.5, 1e-7);
    close(n.denormalize(0.6), 1.1, 1e-6); // 0.5 * 1.6 * 2 - 0.5
    close(n.denormalize(1.2), 1.7, 1e-6);
    // Degenerate q01 == q99: normalizes to 0, maps back to q01.
    let flat = AxisNorm::new(0.3, 0.3).unwrap();
    assert_eq!(flat.normalize(7.0), 0.0);
    assert_eq!(flat.normalize(-1e30), 0.0);
    assert_eq!(flat.normalize_clamped(7.0, 0.2), 0.0);
    assert_eq!(flat.denormalize(0.9), 0.3);
    // Identity for the gripper.
    assert_eq!(AxisNorm::IDENTITY.normalize(0.25), 0.25);
    assert_eq!(AxisNorm::IDENTITY.denormalize(-0.75), -0.75);
}

#[test]
fn axis_norm_rejects_bad_stats() {
    assert!(matches!(
        AxisNorm::new(1.0, 0.0),
        Err(Error::InvalidParameter { name: "q99", .. })
    ));
    assert!(matches!(
        AxisNorm::new(f32::NAN, 0.0),
        Err(Error::InvalidParameter { name: "q01", .. })
    ));
    assert!(matches!(
        AxisNorm::new(0.0, f32::INFINITY),
        Err(Error::InvalidParameter { name: "q99", .. })
    ));
    assert!(matches!(
        AxisNorm::new(f32::NEG_INFINITY, 0.0),
        Err(Error::InvalidParameter { name: "q01", .. })
    ));
    let bad = AxisNorm { q01: 2.0, q99: 1.0 };
    assert!(bad.validate().is_err());
    assert!(AxisNorm::IDENTITY.validate().is_ok());
}

#[test]
fn quantile_sorted_matches_numpy_linear() {
    // numpy default ("linear"): pos = q (n - 1), interpolate between floor and ceil.
    let d = [1.0f32, 2.0, 4.0, 8.0, 16.0];
    // q = 0.01: pos 0.04 -> 1 + 0.04 * (2 - 1) = 1.04
    close(quantile_sorted(&d, 0.01).unwrap(), 1.04, 1e-6);
    // q = 0.99: pos 3.96 -> 8 + 0.96 * (16 - 8) = 15.68
    close(quantile_sorted(&d, 0.99).unwrap(), 15.68, 1e-5);
    // q = 0.5: pos 2 -> 4 exactly; q = 0.6: pos 2.4 -> 4 + 0.4 * 4 = 5.6
    assert_eq!(quantile_sorted(&d, 0.5), Some(4.0));
    close(quantile_sorted(&d, 0.6).unwrap(), 5.6, 1e-6);
    assert_eq!(quantile_sorted(&d, 0.0), Some(1.0));
    assert_eq!(quantile_sorted(&d, 1.0), Some(16.0));
    // np.quantile(np.arange(10) ** 2, 0.25) = 5.25 (pos 2.25 between 4 and 9)
    let sq: Vec<f32> = (0..10).map(|i| (i * i) as f32).collect();
    close(quantile_sorted(&sq, 0.25).unwrap(), 5.25, 1e-6);
    // np.quantile(np.arange(10) ** 2, 0.99): pos 8.91 -> 64 + 0.91 * (81 - 64) = 79.47
    close(quantile_sorted(&sq, 0.99).unwrap(), 79.47, 1e-4);
    assert_eq!(quantile_sorted(&[3.5], 0.37), Some(3.5));
    assert_eq!(quantile_sorted(&[], 0.5), None);
    assert_eq!(quantile_sorted(&d, -0.01), None);
    assert_eq!(quantile_sorted(&d, 1.01), None);
    assert_eq!(quantile_sorted(&d, f64::NAN), None);
}
