#![allow(clippy::unwrap_used, clippy::indexing_slicing)]
//! `HeadSpec::decode_slot` (decode and confidence in one go) against the two calls it replaces,
//! `decode_action` then `slot_confidence`: bit-identical for every decoder of the ablation, both
//! exponentials, every ordering, periodic rotation grids and two-bin grippers; and the same
//! errors on bad input.

mod common;

use actionmap_core::kernels::Portable;
use actionmap_core::math::Exp;
use actionmap_core::synth::{ordered_logits, Order, Rng};
use actionmap_core::{ChunkLogits, Decoder, Error, HeadSpec, TopK, ABLATION};
use common::*;

/// A frame of `slots` slots of `spec`, every branch in `order`, a random gripper.
fn frame(spec: &HeadSpec, order: Order, slots: usize, rng: &mut Rng) -> Vec<f32> {
    let (nt, nr) = (spec.trans_bins(), spec.rot_bins());
    let mut f = vec![0.0; ChunkLogits::frame_len(spec, slots)];
    let (trans, rest) = f.split_at_mut(slots * nt);
    let (rot, grip) = rest.split_at_mut(slots * nr);
    for t in trans.chunks_exact_mut(nt) {
        ordered_logits(&spec.trans_grid, order, rng, t).unwrap();
    }
    if let Some(g) = &spec.rot_grid {
        for r in rot.chunks_exact_mut(nr) {
            ordered_logits(g, order, rng, r).unwrap();
        }
    }
    grip.iter_mut().for_each(|g| *g = 3.0 * rng.normal());
    f
}

fn bits(x: f32) -> u32 {
    x.to_bits()
}

#[test]
fn decode_slot_is_decode_action_then_slot_confidence_bit_for_bit() {
    let mut rng = Rng::new(11);
    let big = HeadSpec::builder(
        actionmap_core::HeadKind::Heatmap,
        actionmap_core::ActionLayout::XYZ_RPY_G,
    )
    .trans_shape([20, 16, 9])
    .rot_shape([8, 8, 8])
    .chunk(3)
    .build()
    .unwrap();
    let mut top = TopK::<1024, 4096>::new();
    let fast: Vec<Decoder> = ABLATION.iter().map(|d| d.with_exp(Exp::Fast)).collect();
    for spec in [spec7(), tiny_spec7(actionmap_core::InputMode::PerSlot), big] {
        for order in Order::ALL {
            let f = frame(&spec, order, spec.chunk(), &mut rng);
            let chunk = ChunkLogits::from_frame(&spec, &f, spec.chunk()).unwrap();
            for d in ABLATION.iter().chain(&fast) {
                for exp in [Exp::Exact, Exp::Fast] {
                    for slot in chunk.iter() {
                        let (a, c) = spec.decode_slot(d, exp, slot, &mut top, &Portable).unwrap();
                        let want_a = spec.decode_action(d, slot, &mut top).unwrap();
                        let want_c = spec
                            .slot_confidence(&d.with_exp(exp), slot, &mut top)
                            .unwrap();
                        let ctx = format!("{d} conf {exp:?} {}", order.name());
                        assert_eq!(
                            a.as_slice().iter().map(|&x| bits(x)).collect::<Vec<_>>(),
                            want_a
                                .as_slice()
                                .iter()
                                .map(|&x| bits(x))
                                .collect::<Vec<_>>(),
                            "{ctx}"
                        );
                        assert_eq!(a.gripper, want_a.gripper, "{ctx}");
                        let pairs = [(Some(c.trans), Some(want_c.trans)), (c.rot, want_c.rot)];
                        for (got, want) in pairs {
                            let key = |c: Option<actionmap_core::Confidence>| {
                                c.map(|c| (bits(c.peak_mass), bits(c.entropy)))
                            };
                            assert_eq!(key(got), key(want), "{ctx}");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn decode_slot_refuses_what_the_two_calls_refuse() {
    let spec = spec7();
    let mut rng = Rng::new(3);
    let mut f = frame(&spec, Order::Random, 1, &mut rng);
    let nt = spec.trans_bins();
    let d = Decoder::default();
    let mut top = TopK::<1024, 4096>::new();
    // A NaN in the rotation branch is named with the branch and its index.
    f[nt + 7] = f32::NAN;
    let slot = ChunkLogits::from_frame(&spec, &f, 1)
        .unwrap()
        .slot(0)
        .unwrap();
    let got = spec.decode_slot(&d, Exp::Fast, slot, &mut top, &Portable);
    assert_eq!(
        got.unwrap_err(),
        spec.decode_action(&d, slot, &mut top).unwrap_err()
    );
    // A k above the scratch's capacity.
    let mut small = TopK::<4, 16>::new();
    let wide: Decoder = "topk:8:1.0".parse().unwrap();
    f[nt + 7] = 0.0;
    let slot = ChunkLogits::from_frame(&spec, &f, 1)
        .unwrap()
        .slot(0)
        .unwrap();
    assert!(matches!(
        spec.decode_slot(&wide, Exp::Exact, slot, &mut small, &Portable),
        Err(Error::TopKTooLarge { .. })
    ));
}
