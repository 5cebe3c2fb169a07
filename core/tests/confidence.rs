#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of heatmap confidence, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::synth::Rng;
use actionmap_core::topk::TopK;
use actionmap_core::{Decoder, Error, Grid3, ABLATION};
use common::*;

#[test]
fn confidence_values() {
    let g = grid_325();
    let mut s = scratch();
    // Uniform logits: normalized entropy 1; mass of k bins = k / 30.
    let u = [1.5f32; 30];
    for (d, mass) in [
        (Decoder::default(), 10.0 / 30.0),
        (Decoder::Mean { k: 3 }, 3.0 / 30.0),
        (Decoder::Argmax, 1.0 / 30.0),
        // The 3x3x3 block around the argmax (flat 0, a corner) clipped to the grid:
        // 2 * 2 * 2 = 8 voxels.
        ("softargmax".parse().unwrap(), 8.0 / 30.0),
    ] {
        let c = d.confidence(&g, &u, &mut s).unwrap();
        close(c.entropy, 1.0, 1e-6);
        close(c.peak_mass, mass, 1e-6);
    }
    // ramp_325 (python): H / ln 30 = 0.94735468; top-10 mass 0.58135676; argmax (flat 3,
    // [0, 0, 3]) mass 0.07364115; its 3x3x3 neighbourhood 0.44528901.
    let z = ramp_325();
    for (d, mass) in [
        (Decoder::default(), 0.581_356_76),
        (Decoder::Argmax, 0.073_641_15),
        ("softargmax:0.1".parse().unwrap(), 0.445_289),
    ] {
        let c = d.confidence(&g, &z, &mut s).unwrap();
        close(c.entropy, 0.947_354_7, 1e-5);
        close(c.peak_mass, mass, 1e-5);
    }
    // One logit 2 above the rest (python): p = e^2 / (e^2 + 29) = 0.2030571,
    // H / ln 30 = 0.9373622.
    let mut p = [0.0f32; 30];
    p[7] = 2.0;
    let c = Decoder::Argmax.confidence(&g, &p, &mut s).unwrap();
    close(c.peak_mass, 0.203_057_1, 1e-6);
    close(c.entropy, 0.937_362_2, 1e-5);
    // One-hot-ish: entropy ~0, peak mass ~1.
    p[7] = 60.0;
    for d in ABLATION {
        let c = d.confidence(&g, &p, &mut s).unwrap();
        assert!(c.entropy < 1e-6, "{d}: {c:?}");
        close(c.peak_mass, 1.0, 1e-6);
    }
    // Errors are typed.
    p[2] = f32::NAN;
    assert!(matches!(
        Decoder::Argmax.confidence(&g, &p, &mut s),
        Err(Error::NonFinite { index: 2, .. })
    ));
    assert!(matches!(
        Decoder::Argmax.confidence(&g, &p[..4], &mut s),
        Err(Error::Length { .. })
    ));
}

#[test]
fn confidence_is_finite_for_extreme_finite_logits() {
    // exp(x - m) underflows to 0 where x - m overflows to -inf; 0 * -inf must not give NaN.
    let g = Grid3::cube(ax(-1.0, 1.0, 4), [4, 1, 1]).unwrap();
    let z = [3e38f32, -3e38, 0.0, 1.0];
    for d in ABLATION {
        let c = d.confidence(&g, &z, &mut scratch()).unwrap();
        assert!(
            c.entropy.is_finite() && c.peak_mass.is_finite(),
            "{d}: {c:?}"
        );
        assert!(c.entropy < 1e-6, "{d}: {c:?}");
        close(c.peak_mass, 1.0, 1e-6);
    }
}

#[test]
fn confidence_pass_in_any_steps_equals_the_one_shot_confidence() {
    // 1,100 bins: four whole blocks of 256 and a partial one.
    let grid = Grid3::cube(ax(-1.0, 1.0, 11), [11, 10, 10]).unwrap();
    let mut rng = Rng::new(3);
    let z: Vec<f32> = (0..grid.bins()).map(|_| 3.0 * rng.normal()).collect();
    let mut top = TopK::<1024, 4096>::new();
    for spec in [
        "topk:10:1.0",
        "topk:5:0.5:fast",
        "softargmax:1.0",
        "mean:100",
        "argmax",
    ] {
        let d: Decoder = spec.parse().unwrap();
        let whole = d.confidence(&grid, &z, &mut top).unwrap();
        for step in [0, 1, 256, 300, 5000] {
            let mut pass = d.confidence_pass(&grid, &z).unwrap();
            let mut calls = 0;
            while !pass.advance(&z, step) {
                calls += 1;
                // Not done yet: finishing is an error naming how far the pass got.
                assert!(matches!(
                    pass.finish(&grid, &z, &mut top),
                    Err(Error::Length {
                        what: What::Logits,
                        expected: 1100,
                        ..
                    })
                ));
            }
            assert!(calls <= 5, "{spec} step {step}: {calls} calls");
            assert_eq!(
                pass.finish(&grid, &z, &mut top).unwrap(),
                whole,
                "{spec} step {step}"
            );
        }
    }
    let mut nan = z.clone();
    nan[7] = f32::NAN;
    let d = Decoder::default();
    assert_eq!(
        d.confidence_pass(&grid, &nan),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 7
        })
    );
    assert!(d.confidence_pass(&grid, &z[..10]).is_err());
}

/// A control loop's confidence: started from the decode's own selection (no pass for the
/// maximum), summed in steps, finished from that selection or its modes; bit-identical to the
/// one-shot confidence of every decoder that selects.
#[test]
fn confidence_after_the_selection_equals_the_one_shot_confidence() {
    let grid = Grid3::cube(ax(-1.0, 1.0, 11), [11, 10, 10]).unwrap();
    let mut rng = Rng::new(5);
    let z: Vec<f32> = (0..grid.bins()).map(|_| 3.0 * rng.normal()).collect();
    let mut top = TopK::<64, 256>::new();
    for spec in [
        "topk:10:1.0",
        "topk:16:0.5:fast",
        "mean:7",
        "argmax",
        "mode:16:0.3:1.0",
        "chain:16:0.3:0.2:1.0:fast",
    ] {
        let d: Decoder = spec.parse().unwrap();
        assert!(d.selects());
        let whole = d.confidence(&grid, &z, &mut top).unwrap();
        for step in [0, 256, 5000] {
            top.start(z.len(), d.top_k()).unwrap();
            while !top.advance(&z, 300).unwrap() {}
            let mut pass = d.confidence_after(&grid, &z, top.selected()).unwrap();
            while !pass.advance(&z, step) {}
            let got = match d.mode_params() {
                Some(m) => pass.finish_modes(&z, &m.cluster(&grid, top.selected_mut())),
                None => pass.finish_selected(&z, top.selected()),
            };
            assert_eq!(got, whole, "{spec} step {step}");
            // A controller's pass sums the peak mass's normalizer alone: the same peak mass
            // to the bit, and no entropy.
            let mut peak = d
                .confidence_after(&grid, &z, top.selected())
                .unwrap()
                .peak_mass_only();
            while !peak.advance(&z, step) {}
            let got = match d.mode_params() {
                Some(m) => peak.finish_modes(&z, &m.cluster(&grid, top.selected_mut())),
                None => peak.finish_selected(&z, top.selected()),
            };
            assert_eq!(got.peak_mass.to_bits(), whole.peak_mass.to_bits(), "{spec}");
            assert!(got.entropy.is_nan(), "{spec}: {got:?}");
        }
    }
    assert!(!"softargmax:0.3".parse::<Decoder>().unwrap().selects());
    assert!(Decoder::default().confidence_after(&grid, &z, &[]).is_err());
}
