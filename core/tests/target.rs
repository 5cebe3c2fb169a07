#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of the Gaussian-blob target, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::{Blob, Error, Grid3};
use common::*;

#[test]
fn blob_values() {
    let g = grid_322();
    // a = [0.2, 0.3, -0.4], sigma = 0.5: per axis exp(-d^2 / 0.5), normalized (python).
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    close_slice(
        q.factor(0),
        &[0.044_647_48, 0.734_212_1, 0.221_140_43],
        1e-6,
    );
    close_slice(q.factor(1), &[0.689_974_5, 0.310_025_5], 1e-6);
    close_slice(q.factor(2), &[0.960_834_3, 0.039_165_72], 1e-6);
    assert!(q.factor(3).is_empty());
    assert_eq!(q.bins(), 12);
    // The dense target, row-major (python, outer product; equals eq. (1) to 6e-17).
    let full = [
        0.029_599_1,
        0.001_206_524_5,
        0.013_299_733,
        0.000_542_126_4,
        0.486_746_73,
        0.019_840_87,
        0.218_709_4,
        0.008_915_077,
        0.146_605_3,
        0.005_975_955,
        0.065_874_01,
        0.002_685_169_7,
    ];
    let mut dense = [0.0f32; 12];
    q.fill(&mut dense).unwrap();
    close_slice(&dense, &full, 1e-6);
    for (i, &e) in full.iter().enumerate() {
        close(q.prob(i), e, 1e-6);
    }
    assert_eq!(q.prob(12), 0.0);
    let mut seen = Vec::new();
    q.for_each(|i, v| seen.push((i, v)));
    assert_eq!(seen.len(), 12);
    for (j, (i, v)) in seen.into_iter().enumerate() {
        assert_eq!(i, j);
        close(v, full[j], 1e-6);
    }
    // Entropy in nats: -sum q ln q = 1.48374354 (python).
    close(q.entropy(), 1.483_743_5, 1e-5);
    // dot with z_i = 0.1 i - 0.5: 0.0365188552 (python).
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    close(q.dot(&z).unwrap(), 0.036_518_855, 1e-6);
    // Length checks.
    assert_eq!(
        q.fill(&mut [0.0; 11]),
        Err(Error::Length {
            what: What::Target,
            expected: 12,
            actual: 11
        })
    );
    assert!(matches!(q.dot(&z[..5]), Err(Error::Length { .. })));
}

#[test]
fn blob_on_a_periodic_axis_wraps() {
    // Periodic -1..1 in 5 bins, a = 0.9, sigma = 0.3: wrapped distances 0.1, 0.6, 0.9, 0.4, 0.1
    // (python). The two ends are the same angle and get the same mass.
    let g = Grid3::new([
        ax(-1.0, 1.0, 5).periodic(true),
        ax(-1.0, 1.0, 1),
        ax(-1.0, 1.0, 1),
    ]);
    let q = Blob::new(&g, [0.9, -1.0, -1.0], 0.3).unwrap();
    close_slice(
        q.factor(0),
        &[
            0.386_188_6,
            0.055_250_72,
            0.004_535_255,
            0.167_836_87,
            0.386_188_6,
        ],
        1e-6,
    );
    assert_eq!(q.factor(1), &[1.0]);
    // The same point on a linear axis puts almost everything on the last bin.
    let lin = Grid3::cube(ax(-1.0, 1.0, 5), [5, 1, 1]).unwrap();
    let q = Blob::new(&lin, [0.9, -1.0, -1.0], 0.3).unwrap();
    assert!(q.factor(0)[0] < 1e-6 && q.factor(0)[4] > 0.6);
}

#[test]
fn blob_for_a_point_outside_the_grid() {
    // eq. (1) is not truncated: a point 0.1 beyond the last center keeps a blob shape. On x
    // (-1, 0, 1), a = 1.1, sigma = 0.5: weights exp(-2 * [2.1^2, 1.1^2, 0.1^2]) normalized =
    // [1.5096e-4, 0.0907, 0.9092] (python).
    let g = Grid3::cube(ax(-1.0, 1.0, 3), [3, 1, 1]).unwrap();
    let q = Blob::new(&g, [1.1, -1.0, -1.0], 0.5).unwrap();
    let e = [(-8.82f64).exp(), (-2.42f64).exp(), (-0.02f64).exp()];
    let t: f64 = e.iter().sum();
    close_slice(q.factor(0), &e.map(|v| (v / t) as f32), 1e-6);
    // Far away, all mass is on the nearest edge bin, for any finite point.
    for a in [1e3f32, 1e10, 1e20, 3e38, f32::MAX] {
        let q = Blob::new(&g, [a, -a, 0.0], 0.1).unwrap();
        assert_eq!(q.factor(0), &[0.0, 0.0, 1.0], "a = {a:e}");
        let mut dense = [0.0f32; 3];
        q.fill(&mut dense).unwrap();
        assert_eq!(dense, [0.0, 0.0, 1.0], "a = {a:e}");
        let q = Blob::new(&g, [-a, 0.0, 0.0], 0.1).unwrap();
        assert_eq!(q.factor(0), &[1.0, 0.0, 0.0], "a = {a:e}");
    }
}

#[test]
fn blob_with_extreme_sigmas_is_finite() {
    // sigma^2 underflows to 0 (1 / (2 sigma^2) = inf): the target is one-hot at the nearest bin.
    let g = Grid3::cube(ax(-1.0, 1.0, 3), [3, 1, 1]).unwrap();
    for s in [1e-20f32, 1e-30, f32::from_bits(1)] {
        let q = Blob::new(&g, [0.3, -1.0, -1.0], s).unwrap();
        assert_eq!(q.factor(0), &[0.0, 1.0, 0.0], "sigma {s:e}");
        // Exactly between two bins: half each.
        let q = Blob::new(&g, [0.5, -1.0, -1.0], s).unwrap();
        assert_eq!(q.factor(0), &[0.0, 0.5, 0.5], "sigma {s:e}");
    }
    // sigma^2 overflows: uniform.
    let q = Blob::new(&g, [0.3, -1.0, -1.0], 1e30).unwrap();
    close_slice(q.factor(0), &[1.0 / 3.0; 3], 1e-7);
    let q = Blob::new(&g, [1e30, -1.0, -1.0], 1e30).unwrap();
    assert!(q.factor(0).iter().all(|v| v.is_finite()));
    close(q.factor(0).iter().sum::<f32>(), 1.0, 1e-6);
}

#[test]
fn blob_rejects_bad_inputs() {
    let g = grid_322();
    for s in [0.0f32, -0.1, f32::NAN, f32::INFINITY] {
        assert!(matches!(
            Blob::new(&g, [0.0; 3], s),
            Err(Error::InvalidParameter { name: "sigma", .. })
        ));
    }
    assert_eq!(
        Blob::new(&g, [0.0, f32::NAN, 0.0], 0.1).map(|_| ()),
        Err(Error::NonFinite {
            what: What::Action,
            index: 1
        })
    );
    assert_eq!(
        Blob::new(&g, [0.0, 0.0, f32::NEG_INFINITY], 0.1).map(|_| ()),
        Err(Error::NonFinite {
            what: What::Action,
            index: 2
        })
    );
}

#[test]
fn blob_dot_shifted_values() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    // sum q (z - 0.6) = 0.0365188552 - 0.6 = -0.5634811448 (python): q sums to 1.
    close(q.dot_shifted(&z, 0.6).unwrap(), -0.563_481_14, 1e-6);
    assert_eq!(q.dot_shifted(&z, 0.0).unwrap(), q.dot(&z).unwrap());
    close(q.dot_shifted(&z, -2.0).unwrap(), 2.036_518_9, 1e-6);
    // Huge logits: 3e38 everywhere but a 0 at flat 4 (q = 0.48674673, python):
    // sum q (z - 3e38) = -3e38 * q_4 = -1.4602402e38.
    let mut big = [3e38f32; 12];
    big[4] = 0.0;
    let d = q.dot_shifted(&big, 3e38).unwrap();
    close(d / 1e38, -1.460_240_2, 1e-6);
    assert_eq!(q.dot_shifted(&[3e38; 12], 3e38).unwrap(), 0.0);
    assert_eq!(
        q.dot_shifted(&z[..11], 0.0),
        Err(Error::Length {
            what: What::Target,
            expected: 12,
            actual: 11
        })
    );
}

#[test]
fn a_blob_on_axes_near_1e38_peaks_at_the_nearest_bin_not_uniformly() {
    // Bins at -1e38, 0, 1e38: squared distances overflow f32, which once made every weight
    // equal. The point 0.4e38 is nearest the middle bin, by 0.4e38 against 0.6e38.
    let wide = ax(-1e38, 1e38, 3);
    let g = Grid3::new([wide, wide, ax(-1.0, 1.0, 2)]);
    let q = Blob::new(&g, [0.4e38, -1e38, 0.9], 0.1).unwrap();
    assert_eq!(q.factor(0), &[0.0, 1.0, 0.0]);
    assert_eq!(q.factor(1), &[1.0, 0.0, 0.0]);
    let sum: f32 = q.factor(2).iter().sum();
    assert!((sum - 1.0).abs() < 1e-6 && q.factor(2)[1] > q.factor(2)[0]);
    // Outside the axis, measured from its end: the end bin.
    let q = Blob::new(&g, [3e38, 0.0, 0.0], 0.1).unwrap();
    assert_eq!(q.factor(0), &[0.0, 0.0, 1.0]);
}
