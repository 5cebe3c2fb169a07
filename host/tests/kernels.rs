#![allow(clippy::unwrap_used, clippy::indexing_slicing)]
//! Every kernel set this CPU runs (AVX-512, AVX2) against the core's portable kernels: the same
//! chunk maxima and finiteness verdict, the same screened blocks and chunk rankings, bit-identical sums (both, and the normalizer alone), and
//! so bit-identical decodes and confidences at the LIBERO grid in every ordering.

use actionmap_core::kernels::{Kernels, Portable};
use actionmap_core::math::{Exp, Lanes};
use actionmap_core::synth::{ordered_logits, Order, Rng};
use actionmap_core::{ActionLayout, Decoder, HeadKind, HeadSpec, SlotLogits, TopK, ABLATION};
use actionmap_host::kernels::Dispatch;

fn inputs(rng: &mut Rng) -> Vec<Vec<f32>> {
    let mut v = Vec::new();
    for n in [
        0, 1, 7, 15, 16, 17, 63, 64, 65, 255, 256, 257, 1000, 4096, 13_824,
    ] {
        v.push((0..n).map(|_| 4.0 * rng.normal()).collect::<Vec<f32>>());
    }
    // Zeros of both signs, huge values whose sums overflow, and equal runs.
    v.push(
        (0..300)
            .map(|i| if i % 3 == 0 { -0.0 } else { 0.0 })
            .collect(),
    );
    v.push(
        (0..300)
            .map(|i| if i % 2 == 0 { f32::MAX } else { 1.0 })
            .collect(),
    );
    v.push(vec![-3.5; 513]);
    v
}

#[test]
fn chunk_maxima_and_verdicts_match_the_portable_kernel() {
    let mut rng = Rng::new(1);
    for k in Dispatch::available() {
        for z in inputs(&mut rng) {
            for chunk in [16, 32, 256, 1024] {
                let n = z.len().div_ceil(chunk);
                let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
                assert_eq!(
                    k.chunk_maxima(&z, chunk, &mut a),
                    Portable.chunk_maxima(&z, chunk, &mut b)
                );
                assert_eq!(a, b, "{k:?}, n {}, chunk {chunk}", z.len());
            }
            // Any one non-finite value anywhere is caught.
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for at in [0, z.len() / 2, z.len().saturating_sub(1)] {
                    if at < z.len() {
                        let mut y = z.clone();
                        y[at] = bad;
                        let mut m = vec![0.0; y.len().div_ceil(256)];
                        assert!(!k.chunk_maxima(&y, 256, &mut m), "{k:?} {bad} at {at}");
                    }
                }
            }
        }
    }
}

#[test]
fn blocks_reaching_match_the_portable_kernel() {
    let mut rng = Rng::new(3);
    for k in Dispatch::available() {
        for z in inputs(&mut rng) {
            let m = z.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            // Bars at, above and below the maximum, at an element (ties count), and beyond.
            let some = z.get(z.len() / 3).copied().unwrap_or(0.0);
            for bar in [m, m + 1.0, m - 2.0, some, f32::NEG_INFINITY, f32::INFINITY] {
                // Every length: tails, exactly 64 blocks, and more than 64 (not screened).
                for len in [
                    z.len(),
                    z.len().min(1024),
                    z.len().min(1023),
                    z.len().min(1040),
                ] {
                    let z = &z[..len];
                    assert_eq!(
                        k.blocks_reaching(z, bar),
                        Portable.blocks_reaching(z, bar),
                        "{k:?}, n {len}, bar {bar}"
                    );
                }
            }
        }
    }
}

#[test]
fn chunk_rankings_match_the_portable_ranking() {
    let mut rng = Rng::new(5);
    let mut maxima = inputs(&mut rng);
    // Ties (few distinct values), monotone runs, and more candidates than the fast path keeps.
    for n in [20, 216, 300] {
        maxima.push((0..n).map(|_| (2.0 * rng.normal()).round()).collect());
        maxima.push((0..n).map(|i| i as f32).collect());
        maxima.push((0..n).map(|i| -(i as f32)).collect());
        maxima.push((0..n).map(|i| if i % 4 == 0 { 1.0 } else { 0.5 }).collect());
    }
    for k in Dispatch::available() {
        for cm in &maxima {
            for kk in (1..=32).filter(|&kk| kk < cm.len()) {
                let (mut a, mut b) = (vec![0u16; kk], vec![0u16; kk]);
                k.rank_top(cm, &mut a, kk);
                Portable.rank_top(cm, &mut b, kk);
                assert_eq!(a, b, "{k:?}, n {}, kk {kk}", cm.len());
            }
        }
    }
}

#[test]
fn exp_sums_are_bit_identical_to_the_portable_kernel() {
    let mut rng = Rng::new(2);
    for k in Dispatch::available() {
        for z in inputs(&mut rng)
            .into_iter()
            .filter(|z| z.iter().all(|x| x.abs() < 1e30))
        {
            let m = z.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            // Also far-off maxima: exponentials that underflow or overflow, the clamp's ends.
            for m in [m, m + 80.0, m + 87.4, m + 200.0, m - 100.0] {
                let (mut a, mut az) = (Lanes([0.5; 8]), Lanes::default());
                let (mut b, mut bz) = (Lanes([0.5; 8]), Lanes::default());
                k.exp_fast_sums(&z, m, &mut a, &mut az);
                Portable.exp_fast_sums(&z, m, &mut b, &mut bz);
                let bits = |l: &Lanes| l.0.map(f32::to_bits);
                assert_eq!(bits(&a), bits(&b), "{k:?} n {} m {m}", z.len());
                assert_eq!(bits(&az), bits(&bz), "{k:?} n {} m {m}", z.len());
                let (mut c, mut d) = (Lanes([0.5; 8]), Lanes([0.5; 8]));
                k.exp_fast_sum(&z, m, &mut c);
                Portable.exp_fast_sum(&z, m, &mut d);
                assert_eq!(bits(&c), bits(&d), "{k:?} n {} m {m}", z.len());
            }
        }
    }
}

#[test]
fn decodes_and_confidences_at_the_libero_grid_are_bit_identical() {
    let spec = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .trans_shape([48, 48, 24])
        .rot_shape([24, 24, 24])
        .build()
        .unwrap();
    let mut rng = Rng::new(3);
    let mut trans = vec![0.0; spec.trans_bins()];
    let mut rot = vec![0.0; spec.rot_bins()];
    let mut top = Box::new(TopK::<1024, 4096>::new());
    let noise = |z: &mut [f32], rng: &mut Rng| z.iter_mut().for_each(|v| *v = rng.normal());
    for case in 0..5 {
        match Order::ALL.get(case) {
            Some(&o) => {
                ordered_logits(&spec.trans_grid, o, &mut rng, &mut trans).unwrap();
                ordered_logits(spec.rot_grid.as_ref().unwrap(), o, &mut rng, &mut rot).unwrap();
            }
            None => {
                noise(&mut trans, &mut rng);
                noise(&mut rot, &mut rng);
            }
        }
        let slot = SlotLogits {
            trans: &trans,
            rot: &rot,
            grip: &[0.3],
        };
        let decoders: Vec<Decoder> = ABLATION
            .iter()
            .map(|d| d.with_exp(Exp::Fast))
            .chain(ABLATION)
            .collect();
        for d in decoders {
            let want = spec
                .decode_slot(&d, Exp::Fast, slot, &mut *top, &Portable)
                .unwrap();
            for k in Dispatch::available() {
                let got = spec
                    .decode_slot(&d, Exp::Fast, slot, &mut *top, &k)
                    .unwrap();
                assert_eq!(got, want, "{d} with {k:?}, case {case}");
                let a = spec.decode_action_with(&d, slot, &mut *top, &k).unwrap();
                assert_eq!(a, want.0, "{d} with {k:?}, case {case}");
            }
        }
    }
}

/// The selection through each kernel set's screen (one pass per section of a visited chunk)
/// is the portable one's (block by block), entry for entry in the same heap order (the decodes
/// sum in that order), with chunks of one section and, in a chunk table too small for the grid
/// (chunks of 8,192), of several; every ordering and noise.
#[test]
fn selections_through_the_screen_match_the_portable_kernel() {
    let spec = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .trans_shape([48, 48, 24])
        .build()
        .unwrap();
    let mut rng = Rng::new(4);
    let mut z = vec![0.0; spec.trans_bins()];
    let mut wide = Box::new(TopK::<1024, 4096>::new());
    let mut narrow = TopK::<64, 8>::new();
    for case in 0..=Order::ALL.len() {
        match Order::ALL.get(case) {
            Some(&o) => ordered_logits(&spec.trans_grid, o, &mut rng, &mut z).unwrap(),
            None => z.iter_mut().for_each(|v| *v = rng.normal()),
        }
        for k in [1, 10, 16, 33, 64] {
            for kern in Dispatch::available() {
                let what = format!("k {k}, {kern:?}, case {case}");
                let want = selection(&mut narrow, &z, k, &Portable);
                assert_eq!(selection(&mut narrow, &z, k, &kern), want, "M = 8, {what}");
                let want = selection(&mut *wide, &z, k, &Portable);
                assert_eq!(selection(&mut *wide, &z, k, &kern), want, "{what}");
            }
        }
    }
}

/// The `k` largest of `z` through `kernels`, as the heap holds them: (index, value bits).
fn selection<const K: usize, const M: usize>(
    top: &mut TopK<K, M>,
    z: &[f32],
    k: usize,
    kernels: &impl Kernels,
) -> Vec<(u32, u32)> {
    let sel = top.select_with(z, k, kernels).unwrap();
    sel.iter().map(|c| (c.index, c.value.to_bits())).collect()
}

/// The trainer's loss gradient, compiled for each kernel set: the core's bits, loss and
/// gradient, on the LIBERO grids' targets (ordered, noisy and huge logits).
#[test]
fn loss_gradients_are_the_cores_bit_for_bit() {
    let spec = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .trans_shape([48, 48, 24])
        .rot_shape([24, 24, 24])
        .build()
        .unwrap();
    let mut rng = Rng::new(11);
    for case in 0..6 {
        let action: Vec<f32> = (0..7).map(|_| rng.range(-1.2, 1.2)).collect();
        let target = spec.target(&action).unwrap();
        let mut z = vec![0.0; spec.trans_bins()];
        match Order::ALL.get(case) {
            Some(&o) => ordered_logits(&spec.trans_grid, o, &mut rng, &mut z).unwrap(),
            None => z.iter_mut().for_each(|v| *v = 1e30 * rng.normal()),
        }
        let mut want = z.clone();
        let loss = actionmap_core::loss::soft_cross_entropy_grad(&mut want, &target.trans, 0.01);
        for d in Dispatch::available() {
            let mut got = z.clone();
            let l = d.soft_cross_entropy_grad(&mut got, &target.trans, 0.01);
            assert_eq!(
                l.map(f32::to_bits),
                loss.map(f32::to_bits),
                "{d:?} case {case}"
            );
            assert!(
                got.iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{d:?} case {case}"
            );
        }
    }
}
