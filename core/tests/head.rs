#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of the forward pass, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::spec::{Kind, Param};
use actionmap_core::synth::Rng;
use actionmap_core::{
    ActionLayout, Axis, AxisNorm, Error, Grid3, Head, HeadSpec, InputMode, LogitsMut, SlotPass,
};
use common::*;

/// Hand-written reference forward of one slot: reads the parameters in the PyTorch order
/// written out here (not through `HeadSpec::tensors`). Returns (trans, rot, grip).
fn ref_forward(s: &HeadSpec, params: &[f32], features: &[f32], t: usize) -> [Vec<f64>; 3] {
    let p: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
    let mut at = 0;
    let mut take = |n: usize| {
        let v = p[at..at + n].to_vec();
        at += n;
        v
    };
    let (h, d) = (s.in_dim as usize, s.hidden as usize);
    let embed = if s.input == InputMode::PerObservation {
        take(s.chunk() * h)
    } else {
        vec![]
    };
    let (ln_w, ln_b) = (take(h), take(h));
    let (w1, b1) = (take(d * h), take(d));
    let mut blocks = Vec::new();
    for _ in 0..s.blocks {
        blocks.push((take(d), take(d), take(d * d), take(d)));
    }
    let th = s.trans_hidden as usize;
    let (tw0, tb0) = (take(th * d), take(th));
    let (tw2, tb2) = (take(s.trans_bins() * th), take(s.trans_bins()));
    let rot_w = s.rot_grid.map(|_| {
        let rh = s.rot_hidden as usize;
        (
            take(rh * d),
            take(rh),
            take(s.rot_bins() * rh),
            take(s.rot_bins()),
        )
    });
    let (gw, gb) = (take(s.grip_bins() * d), take(s.grip_bins()));
    assert_eq!(at, p.len(), "reference read every parameter");

    let f: Vec<f64> = features.iter().map(|&v| f64::from(v)).collect();
    let x: Vec<f64> = match s.input {
        InputMode::PerSlot => f[t * h..(t + 1) * h].to_vec(),
        InputMode::PerObservation => (0..h).map(|i| f[i] + embed[t * h + i]).collect(),
    };
    let mut a = ref_linear(&w1, &b1, &ref_ln(&x, &ln_w, &ln_b), true);
    for (g, b, w, bb) in &blocks {
        let y = ref_linear(w, bb, &ref_ln(&a, g, b), true);
        a = a.iter().zip(&y).map(|(a, y)| a + y).collect();
    }
    let trans = ref_linear(&tw2, &tb2, &ref_linear(&tw0, &tb0, &a, true), false);
    let rot = rot_w
        .map(|(w0, b0, w2, b2)| ref_linear(&w2, &b2, &ref_linear(&w0, &b0, &a, true), false))
        .unwrap_or_default();
    let grip = ref_linear(&gw, &gb, &a, false);
    [trans, rot, grip]
}

#[test]
fn forward_per_slot_matches_hand_values() {
    let s = tiny_spec(InputMode::PerSlot);
    assert_eq!(s.param_count().unwrap(), 39);
    let params = tiny_params(39);
    let features = tiny_features(6);
    let head = Head::new(s.clone(), &params).unwrap();
    let (t, r, g) = run_forward(&head, &features);
    assert!(r.is_empty());
    // python one-off (f64) of LN -> Linear -> ReLU -> x + ReLU(Linear(LN(x))) -> branches,
    // with the same parameter and feature formulas.
    close_slice(
        &t,
        &[1.095_223_1, 1.033_967_1, 0.418_555_27, 0.213_862_31],
        1e-5,
    );
    close_slice(&g, &[-0.580_474_9, 0.000_892_245], 1e-5);
    // And the in-test reference agrees.
    for slot in 0..2 {
        let [rt, _, rg] = ref_forward(&s, &params, &features, slot);
        for (a, b) in t[slot * 2..slot * 2 + 2].iter().zip(&rt) {
            close(*a, *b as f32, 1e-5);
        }
        close(g[slot], rg[0] as f32, 1e-5);
    }
    // The tensors the head reads are the ones named in the spec.
    assert_eq!(head.tensor(Param::Grip, Kind::Bias), &params[38..39]);
    assert_eq!(head.tensor(Param::InProj, Kind::Weight), &params[6..12]);
    assert!(head.tensor(Param::RotOut, Kind::Weight).is_empty());
    assert_eq!(head.params().len(), 39);
}

#[test]
fn forward_per_observation_adds_slot_embedding() {
    for s in [
        tiny_spec(InputMode::PerObservation),
        tiny_spec7(InputMode::PerObservation),
        tiny_spec7(InputMode::PerSlot),
    ] {
        let n = s.param_count().unwrap();
        let mut params = tiny_params(n);
        if s.input == InputMode::PerObservation {
            // tiny_params' embedding rows differ by a constant, which LayerNorm removes; give
            // the slots embeddings that differ in shape.
            for (i, p) in params[..s.chunk() * 3].iter_mut().enumerate() {
                *p = (1.3 * i as f32).sin();
            }
        }
        let features = tiny_features(s.feature_len());
        let head = Head::new(s.clone(), &params).unwrap();
        let (t, r, g) = run_forward(&head, &features);
        for slot in 0..s.chunk() {
            let [rt, rr, rg] = ref_forward(&s, &params, &features, slot);
            let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
            for (a, b) in t[slot * nt..(slot + 1) * nt].iter().zip(&rt) {
                close(*a, *b as f32, 1e-5);
            }
            for (a, b) in r[slot * nr..(slot + 1) * nr].iter().zip(&rr) {
                close(*a, *b as f32, 1e-5);
            }
            for (a, b) in g[slot * ng..(slot + 1) * ng].iter().zip(&rg) {
                close(*a, *b as f32, 1e-5);
            }
        }
        if s.input == InputMode::PerObservation {
            // The two slots see the same features but different embeddings.
            assert_ne!(t[..s.trans_bins()], t[s.trans_bins()..]);
            assert_eq!(
                head.tensor(Param::SlotEmbed, Kind::Weight),
                &params[..s.chunk() * 3]
            );
        }
    }
}

#[test]
fn input_norm_standardizes_features_before_the_trunk() {
    for input in [InputMode::PerSlot, InputMode::PerObservation] {
        let plain = tiny_spec7(input);
        let spec = plain
            .clone()
            .into_builder()
            .input_norm(true)
            .build()
            .unwrap();
        let h = spec.in_dim as usize;
        assert_eq!(spec.fixed_params(), 2 * h);
        assert_eq!(
            spec.param_count().unwrap(),
            plain.param_count().unwrap() + 2 * h
        );
        let names: Vec<String> = spec
            .tensors()
            .unwrap()
            .iter()
            .take(2)
            .map(|t| t.to_string())
            .collect();
        assert_eq!(names, ["input_norm.weight", "input_norm.bias"]);
        // scale 1/std, shift -mean/std per dimension, then the plain head's parameters.
        let (scale, shift) = ([0.5f32, 4.0, 2.0], [-1.0f32, 0.25, 3.0]);
        let rest = tiny_params(plain.param_count().unwrap());
        let params: Vec<f32> = scale.iter().chain(&shift).chain(&rest).copied().collect();
        let raw = tiny_features(spec.feature_len());
        let std: Vec<f32> = raw
            .iter()
            .enumerate()
            .map(|(i, &x)| x * scale[i % h] + shift[i % h])
            .collect();
        let head = Head::new(spec, &params).unwrap();
        assert_eq!(head.tensor(Param::InputNorm, Kind::Weight), &scale);
        let reference = Head::new(plain, &rest).unwrap();
        // Bit for bit: the same affine, then the same pass.
        assert_eq!(run_forward(&head, &raw), run_forward(&reference, &std));
        let mut row = raw[..h].to_vec();
        reference.standardize(&mut row);
        assert_eq!(
            row,
            raw[..h],
            "a head without input_norm leaves features alone"
        );
    }
}

#[test]
fn forward_slot_matches_forward_and_checks_inputs() {
    let s = tiny_spec7(InputMode::PerSlot);
    let params = tiny_params(s.param_count().unwrap());
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let (t, r, g) = run_forward(&head, &features);
    let mut scratch = vec![0.0; s.scratch_len()];
    for slot in 0..2 {
        let (mut ts, mut rs, mut gs) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
        head.forward_slot(
            slot,
            &features,
            &mut scratch,
            LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            },
        )
        .unwrap();
        assert_eq!(ts, t[slot * 2..slot * 2 + 2]);
        assert_eq!(rs, r[slot * 2..slot * 2 + 2]);
        assert_eq!(gs, g[slot * 2..slot * 2 + 2]);
    }
    let (mut ts, mut rs, mut gs) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
    assert!(head
        .forward_slot(
            2,
            &features,
            &mut scratch,
            LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            },
        )
        .is_err());
    // Wrong sizes and non-finite features.
    let mut sc = vec![0.0; s.scratch_len()];
    let (mut t, mut r, mut g) = (vec![0.0; 4], vec![0.0; 4], vec![0.0; 4]);
    let mut call = |f: &[f32], sc: &mut [f32], t: &mut [f32]| {
        head.forward(
            f,
            sc,
            LogitsMut {
                trans: t,
                rot: &mut r,
                grip: &mut g,
            },
        )
    };
    assert_eq!(
        call(&features[..5], &mut sc, &mut t),
        Err(Error::Length {
            what: What::Features,
            expected: 6,
            actual: 5
        })
    );
    assert_eq!(
        call(&features, &mut sc, &mut t[..3]),
        Err(Error::Length {
            what: What::Translation,
            expected: 4,
            actual: 3
        })
    );
    assert!(matches!(
        call(&features, &mut vec![0.0; s.scratch_len() - 1], &mut t),
        Err(Error::Length {
            what: What::Scratch,
            ..
        })
    ));
    let mut nan = features.clone();
    nan[4] = f32::NAN;
    assert_eq!(
        call(&nan, &mut sc, &mut t),
        Err(Error::NonFinite {
            what: What::Features,
            index: 4
        })
    );
    assert_eq!(
        Head::new(s.clone(), &params[1..]).map(|_| ()),
        Err(Error::Length {
            what: What::Payload,
            expected: params.len(),
            actual: params.len() - 1
        })
    );
}

#[test]
fn forward_equals_forward_slot_bit_for_bit() {
    for (input, rot) in [
        (InputMode::PerSlot, false),
        (InputMode::PerObservation, true),
    ] {
        let mut s = HeadSpec::example().unwrap();
        s.input = input;
        s.chunk = 3;
        if rot {
            s.layout = ActionLayout::XYZ_RPY_G;
            s.norm = core::iter::repeat_n(AxisNorm::IDENTITY, 7).collect();
            s.rot_grid = Some(Grid3::cube(Axis::padded(0.0, 1).unwrap(), [5, 5, 5]).unwrap());
            s.rot_hidden = 9;
        }
        let mut rng = Rng::new(5);
        let params: Vec<f32> = (0..s.param_count().unwrap())
            .map(|_| 0.3 * rng.normal())
            .collect();
        let head = Head::new(s.clone(), &params).unwrap();
        let features: Vec<f32> = (0..s.feature_len()).map(|_| rng.normal()).collect();
        let (nt, nr, ng, c) = (s.trans_bins(), s.rot_bins(), s.grip_bins(), s.chunk());
        let (mut t, mut r, mut g) = (vec![0.0; c * nt], vec![0.0; c * nr], vec![0.0; c * ng]);
        let mut scratch = vec![0.0; s.scratch_len()];
        let out = LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        };
        head.forward(&features, &mut scratch, out).unwrap();
        let mut slot_scratch = vec![0.0; s.slot_scratch_len()];
        for k in 0..c {
            let (mut ts, mut rs, mut gs) = (vec![0.0; nt], vec![0.0; nr], vec![0.0; ng]);
            let out = LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            };
            head.forward_slot(k, &features, &mut slot_scratch, out)
                .unwrap();
            assert_eq!(&t[k * nt..][..nt], &ts[..]);
            assert_eq!(&r[k * nr..][..nr], &rs[..]);
            assert_eq!(&g[k * ng..][..ng], &gs[..]);
            // The split pass, in steps of one row up to whole layers: the same logits.
            for macs in [0, 1, 7, 40, 1000] {
                let mut split = vec![0.0; nt + nr + ng];
                let mut pass = SlotPass::new(k);
                let mut steps = 0;
                while !head
                    .advance_slot(
                        &mut pass,
                        &features,
                        &mut slot_scratch,
                        LogitsMut::split_frame(&s, &mut split, 1).unwrap(),
                        macs,
                    )
                    .unwrap()
                {
                    steps += 1;
                }
                assert!(pass.is_done() && steps > 3, "macs {macs}: {steps} steps");
                assert_eq!(&split[..nt], &ts[..], "macs {macs}");
                assert_eq!(&split[nt..nt + nr], &rs[..], "macs {macs}");
                assert_eq!(&split[nt + nr..], &gs[..], "macs {macs}");
            }
        }
        let mut pass = SlotPass::new(c);
        let mut split = vec![0.0; nt + nr + ng];
        let out = LogitsMut::split_frame(&s, &mut split, 1).unwrap();
        assert!(head
            .advance_slot(&mut pass, &features, &mut slot_scratch, out, 10)
            .is_err());
        // forward needs its larger scratch; one slot's is too short for it.
        let out = LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        };
        let short = head.forward(&features, &mut slot_scratch, out);
        assert!(matches!(
            short,
            Err(Error::Length { what: What::Scratch, expected, .. }) if expected == s.scratch_len()
        ));
    }
}
