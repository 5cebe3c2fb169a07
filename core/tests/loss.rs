#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of losses and their gradients, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::{loss, Blob, Error};
use common::*;

#[test]
fn soft_cross_entropy_and_gradient_values() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    // CE = logsumexp(z) - q . z = 2.55726719 (python).
    close(loss::soft_cross_entropy(&z, &q).unwrap(), 2.557_267_2, 2e-6);
    // Gradient of 0.25 * CE: 0.25 * (softmax(z) - q) (python).
    let mut grad = z.clone();
    let ce = loss::soft_cross_entropy_grad(&mut grad, &q, 0.25).unwrap();
    close(ce, 2.557_267_2, 2e-6);
    close_slice(
        &grad,
        &[
            0.003_932_727,
            0.012_222_72,
            0.010_516_616,
            0.015_161_746,
            -0.104_780_58,
            0.013_723_92,
            -0.034_028_19,
            0.020_592_087,
            -0.011_430_378,
            0.026_379_468,
            0.014_336_432,
            0.033_373_425,
        ],
        1e-6,
    );
    // The gradient of a softmax CE sums to zero.
    assert!(grad.iter().sum::<f32>().abs() < 1e-6);
    // At z = ln q, CE equals the entropy of q (its minimum).
    let mut lq = [0.0f32; 12];
    q.fill(&mut lq).unwrap();
    lq.iter_mut().for_each(|v| *v = v.ln());
    close(
        loss::soft_cross_entropy(&lq, &q).unwrap(),
        1.483_743_5,
        1e-5,
    );
    // Errors: NaN (first index reported), wrong length.
    let mut bad = z.clone();
    bad[4] = f32::NAN;
    bad[9] = f32::INFINITY;
    assert_eq!(
        loss::soft_cross_entropy(&bad, &q),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 4
        })
    );
    assert_eq!(
        loss::soft_cross_entropy_grad(&mut bad, &q, 1.0),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 4
        })
    );
    assert!(matches!(
        loss::soft_cross_entropy(&z[..11], &q),
        Err(Error::Length {
            what: What::Target,
            ..
        })
    ));
}

#[test]
fn one_hot_cross_entropy_gradient_values() {
    // z = [0.5, -1, 2], label 1: CE = lse(z) - z_1 = 3.2413113; grad = 0.5 (softmax - e_1)
    // = [0.0876452, -0.4804437, 0.3927985] (python).
    let mut z = [0.5f32, -1.0, 2.0];
    let ce = loss::one_hot_cross_entropy_grad(&mut z, 1, 0.5).unwrap();
    close(ce, 3.241_311_3, 1e-6);
    close_slice(&z, &[0.087_645_2, -0.480_443_7, 0.392_798_5], 1e-6);
    // Two bins (the paper's gripper): z = [0, 0], label 0 -> ln 2, grad [-0.5, 0.5].
    let mut z = [0.0f32, 0.0];
    close(
        loss::one_hot_cross_entropy_grad(&mut z, 0, 1.0).unwrap(),
        core::f32::consts::LN_2,
        1e-7,
    );
    close_slice(&z, &[-0.5, 0.5], 1e-7);
    let mut bad = [0.0f32, f32::NAN];
    assert_eq!(
        loss::one_hot_cross_entropy_grad(&mut bad, 0, 1.0),
        Err(Error::NonFinite {
            what: What::Gripper,
            index: 1
        })
    );
}

#[test]
fn bce_with_logits_values() {
    // max(z, 0) - z y + ln(1 + e^-|z|) and sigmoid(z) - y (python).
    for (z, y, l, g) in [
        (0.7f32, true, 0.403_186_05f32, -0.331_812_23f32),
        (0.7, false, 1.103_186_1, 0.668_187_8),
        (-3.0, true, 3.048_587_3, -0.952_574_1),
        (-3.0, false, 0.048_587_35, 0.047_425_874),
        (0.0, true, core::f32::consts::LN_2, -0.5),
        (0.0, false, core::f32::consts::LN_2, 0.5),
        (100.0, false, 100.0, 1.0),
        (-100.0, true, 100.0, -1.0),
        (100.0, true, 0.0, 0.0),
        (-100.0, false, 0.0, 0.0),
    ] {
        close(loss::bce_with_logits(z, y), l, 1e-6 * l.max(1.0));
        close(loss::bce_with_logits_grad(z, y), g, 1e-6);
    }
    // Stable for huge logits (no overflow to inf or NaN).
    assert_eq!(loss::bce_with_logits(1e30, false), 1e30);
    assert_eq!(loss::bce_with_logits(1e30, true), 0.0);
    // Its gradient is the derivative: central difference at z = 0.7.
    let h = 1e-2f32;
    let fd =
        (loss::bce_with_logits(0.7 + h, true) - loss::bce_with_logits(0.7 - h, true)) / (2.0 * h);
    close(fd, loss::bce_with_logits_grad(0.7, true), 1e-4);
    // L1 baseline: mean |p - t|.
    close(
        loss::l1(&[0.5, -0.5, 1.0], &[0.0, 0.0, 0.0]),
        2.0 / 3.0,
        1e-7,
    );
}

#[test]
fn l1_gradient_values() {
    for (p, t, g) in [
        (0.5f32, 0.2f32, 1.0f32),
        (0.2, 0.5, -1.0),
        (0.3, 0.3, 0.0),
        (-0.0, 0.0, 0.0),
        (f32::from_bits(1), 0.0, 1.0),
        (-3e38, 3e38, -1.0),
        (1e30, -1e30, 1.0),
    ] {
        assert_eq!(loss::l1_grad(p, t), g, "({p}, {t})");
    }
    // It is the derivative of l1 times the dimension: central differences away from the kinks.
    let pred = [0.5f32, -0.25, 1.0, 0.1];
    let target = [0.0f32, 0.0, 2.0, 0.4];
    close(
        loss::l1(&pred, &target),
        (0.5 + 0.25 + 1.0 + 0.3) / 4.0,
        1e-7,
    );
    let h = 1e-2f32;
    for i in 0..4 {
        let (mut a, mut b) = (pred, pred);
        a[i] += h;
        b[i] -= h;
        let fd = (loss::l1(&a, &target) - loss::l1(&b, &target)) / (2.0 * h);
        close(fd, loss::l1_grad(pred[i], target[i]) / 4.0, 1e-4);
    }
}

#[test]
fn soft_cross_entropy_is_exact_for_huge_finite_logits() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    // Offsets in multiples of 1/8: exact next to +-2^20 (ulp 1/8). CE(o) = 2.4582874739
    // (python); the softmax is shift invariant, so c + o gives the same loss.
    let o: Vec<f32> = (0..12).map(|i| ((i * 7) % 11) as f32 / 8.0 - 0.5).collect();
    let base = loss::soft_cross_entropy(&o, &q).unwrap();
    close(base, 2.458_287_5, 2e-6);
    for c in [1_048_576.0f32, -1_048_576.0, 1_048_575.5] {
        let z: Vec<f32> = o.iter().map(|v| v + c).collect();
        assert!(z.iter().zip(&o).all(|(z, o)| z - c == *o), "exact offsets");
        close(loss::soft_cross_entropy(&z, &q).unwrap(), base, 1e-4);
        let mut grad = z.clone();
        close(
            loss::soft_cross_entropy_grad(&mut grad, &q, 1.0).unwrap(),
            base,
            1e-4,
        );
    }
    // All logits 3e38 plus small offsets: in f32 the offsets vanish (the ulp there is 2e31),
    // leaving twelve equal logits, whose loss is ln 12 = 2.4849066 whatever q (it sums to 1).
    for c in [3e38f32, -3e38, f32::MAX, 1e30] {
        let z: Vec<f32> = o.iter().map(|v| v + c).collect();
        assert!(z.iter().all(|&v| v == c));
        close(loss::soft_cross_entropy(&z, &q).unwrap(), 12f32.ln(), 1e-4);
        let mut grad = z.clone();
        close(
            loss::soft_cross_entropy_grad(&mut grad, &q, 1.0).unwrap(),
            12f32.ln(),
            1e-4,
        );
        // The gradient is softmax - q = 1/12 - q.
        for (i, gr) in grad.iter().enumerate() {
            close(*gr, 1.0 / 12.0 - q.prob(i), 1e-6);
        }
    }
}

#[test]
fn one_hot_cross_entropy_is_exact_for_huge_logits() {
    // Logits [0, 0.5], label 0: CE = ln(1 + e^0.5) = 0.9740770, grad = softmax - e_0 =
    // [sigmoid(-0.5) - 1, sigmoid(0.5)] = [-0.6224593, 0.6224593] (python). Shifted by +-2^20
    // (exact offsets), or both at 3e38 (offsets [0, 0]: ln 2, [-0.5, 0.5]), the loss is the
    // offsets' (before the fix: 1.0 and 0.0, with gradients [-0.632, 0.607] and [0, 1]).
    for (z, ce, grad) in [
        ([0.0f32, 0.5], 0.974_077, [-0.622_459_3, 0.622_459_3]),
        (
            [1_048_576.0, 1_048_576.5],
            0.974_077,
            [-0.622_459_3, 0.622_459_3],
        ),
        (
            [-1_048_576.0, -1_048_575.5],
            0.974_077,
            [-0.622_459_3, 0.622_459_3],
        ),
        ([3e38, 3e38], core::f32::consts::LN_2, [-0.5, 0.5]),
        ([-f32::MAX, -f32::MAX], core::f32::consts::LN_2, [-0.5, 0.5]),
    ] {
        let mut g = z;
        close(
            loss::one_hot_cross_entropy_grad(&mut g, 0, 1.0).unwrap(),
            ce,
            1e-6,
        );
        close_slice(&g, &grad, 1e-6);
    }
    // A spread beyond f32: the loss overflows to +inf (it is 6e38), the gradient stays exact.
    let mut g = [-3e38f32, 3e38];
    assert_eq!(
        loss::one_hot_cross_entropy_grad(&mut g, 0, 0.5).unwrap(),
        f32::INFINITY
    );
    assert_eq!(g, [-0.5, 0.5]);
}
