#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of shared kernels, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::math::Exp;
use actionmap_core::Error;
use common::*;

#[test]
fn math_kernels() {
    use actionmap_core::math;
    // ln(e^0 + e^1 + e^2) = 2.4076059644 (python).
    close(
        math::log_sum_exp(&[0.0, 1.0, 2.0], Exp::Exact),
        2.407_606,
        1e-6,
    );
    close(
        math::log_sum_exp(&[1000.0, 1000.0], Exp::Exact),
        1000.0 + core::f32::consts::LN_2,
        1e-3,
    );
    assert_eq!(math::log_sum_exp(&[], Exp::Exact), f32::NEG_INFINITY);
    // 1..=20 summed: 210; dot of [1..=11] with itself: 506.
    let v: Vec<f32> = (1..=20).map(|i| i as f32).collect();
    assert_eq!(math::sum(&v), 210.0);
    assert_eq!(math::dot(&v[..11], &v[..11]), 506.0);
    assert_eq!(math::max_finite(&v, What::Logits), Ok(20.0));
    assert_eq!(math::max_finite(&[], What::Logits), Ok(f32::NEG_INFINITY));
    let mut w = v.clone();
    w[13] = f32::NAN;
    assert_eq!(
        math::check_finite(&w, What::Rotation),
        Err(Error::NonFinite {
            what: What::Rotation,
            index: 13
        })
    );
    assert_eq!(math::lane_max(&w), None);
    close(math::sigmoid(2.0), 0.880_797_1, 1e-7);
    assert_eq!(math::sigmoid(-1e30), 0.0);
    assert_eq!(math::sigmoid(1e30), 1.0);
    // exp_fast is within 1 ulp (1.2e-7 relative) of libm's expf (see
    // exp_fast_is_within_one_ulp_of_libm).
    close(
        Exp::Fast.exp(1.5),
        libm::expf(1.5),
        1.2e-7 * libm::expf(1.5),
    );
    assert_eq!(Exp::Fast.exp(f32::NEG_INFINITY), 0.0);
    assert_eq!(Exp::Exact.exp(0.0), 1.0);
}

#[test]
fn exp_fast_is_within_one_ulp_of_libm() {
    use actionmap_core::math::exp_fast;
    // A sweep of the normal range (the doc's 48-million-point sweep, thinned for debug builds).
    let (lo, hi) = (-87.336_55f32, 88.722_83f32);
    let n = 200_000;
    for i in 0..=n {
        let x = lo + (hi - lo) * (i as f32 / n as f32);
        let (a, b) = (exp_fast(x), libm::expf(x));
        assert!(
            a.to_bits().abs_diff(b.to_bits()) <= 1,
            "exp_fast({x}) = {a:e}, expf = {b:e}"
        );
    }
    for x in [0.0f32, -0.0, 1.0, -1.0, 0.5, 1e-8, -1e-30] {
        assert!(
            exp_fast(x).to_bits().abs_diff(libm::expf(x).to_bits()) <= 1,
            "{x}"
        );
    }
    assert_eq!(exp_fast(0.0), 1.0);
    // The ends: 0 below -87.34 (where expf turns subnormal), inf above ln(f32::MAX).
    for x in [-87.34f32, -100.0, -1e30, f32::NEG_INFINITY] {
        assert_eq!(exp_fast(x), 0.0, "{x}");
    }
    for x in [88.73f32, 100.0, 1e30, f32::INFINITY] {
        assert_eq!(exp_fast(x), f32::INFINITY, "{x}");
    }
    assert!(exp_fast(f32::NAN).is_nan());
    assert!(exp_fast(88.722_83).is_finite());
}
