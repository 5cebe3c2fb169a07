#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! The chain over a chunk, the carry across chunks and the product of experts: hand cases.

mod common;

use actionmap_core::coherence::{choose, ensemble_chunk, product_of_experts, MAX_SLOTS};
use actionmap_core::math::Exp;
use actionmap_core::spec::HeadKind;
use actionmap_core::{
    Action, ActionLayout, AxisNorm, Carry, ChainParams, ChunkLogits, Decoder, Error, Grid3,
    HeadSpec, ModeParams, Modes, TopK,
};
use common::{ax, close};

/// x: 21 bins over [-1, 1] (step 0.1), y and z single bins.
fn line() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 21), ax(0.0, 1.0, 1), ax(0.0, 1.0, 1)])
}

fn mode_params() -> ModeParams {
    ModeParams {
        k: 8,
        radius: 0.3,
        temperature: 1.0,
        exp: Exp::Exact,
    }
}

/// Two blobs: bin 4 (x = -0.6) with logit `left`, bin 16 (x = +0.6) with `right`.
fn two_modes(left: f32, right: f32) -> Vec<f32> {
    let mut z = vec![-30.0f32; 21];
    (z[4], z[16]) = (left, right);
    z
}

fn modes_of(slots: &[(f32, f32)]) -> Vec<Modes> {
    let mut top = TopK::<64, 64>::new();
    slots
        .iter()
        .map(|&(l, r)| {
            mode_params()
                .modes(&line(), &two_modes(l, r), &mut top)
                .unwrap()
        })
        .collect()
}

fn xs(slots: &[Modes], picked: &[u8]) -> Vec<f32> {
    slots
        .iter()
        .zip(picked)
        .map(|(m, &i)| m.as_slice()[usize::from(i)].point[0])
        .collect()
}

#[test]
fn the_chain_keeps_one_mode_where_per_slot_choices_flip() {
    let g = line();
    let slots = modes_of(&[(5.0, 4.0), (4.8, 5.0), (5.0, 4.9), (4.7, 5.0)]);
    let per_slot: Vec<f32> = slots
        .iter()
        .map(|m| m.strongest().unwrap().point[0])
        .collect();
    assert_eq!(
        per_slot.iter().map(|x| x.signum()).collect::<Vec<_>>(),
        [-1.0, 1.0, -1.0, 1.0]
    );
    let mut picked = [0u8; 4];
    choose(&g, &slots, 0.2, None, &mut picked).unwrap();
    // All left (the cost of a switch, 1.2^2 / (2 * 0.04) = 18, dwarfs the shares) and left
    // beats right overall: slot shares favour left by 1 - 0.2 + 0.1 - 0.3 = 0.6 in logits.
    for x in xs(&slots, &picked) {
        close(x, -0.6, 1e-6);
    }
    // A loose chain (S large) follows each slot's strongest mode.
    choose(&g, &slots, 100.0, None, &mut picked).unwrap();
    for (x, p) in xs(&slots, &picked).iter().zip(&per_slot) {
        close(*x, *p, 1e-6);
    }
}

#[test]
fn the_chain_cost_is_the_documented_sum() {
    // Slot 0 prefers left by 1 logit, slot 1 prefers right by 3: with S = 1 the jump costs
    // 1.44 / 2 = 0.72, so switching (cost -ln s0(L) - ln s1(R) + 0.72) beats staying left.
    let g = line();
    let slots = modes_of(&[(5.0, 4.0), (2.0, 5.0)]);
    let share = |a: f32, b: f32| -(1.0 / (1.0 + (b - a).exp())).ln();
    let stay_left = share(5.0, 4.0) + share(2.0, 5.0);
    let switch = share(5.0, 4.0) + share(5.0, 2.0) + 0.72;
    let stay_right = share(4.0, 5.0) + share(5.0, 2.0);
    assert!(switch < stay_left && switch < stay_right);
    let mut picked = [0u8; 2];
    choose(&g, &slots, 1.0, None, &mut picked).unwrap();
    let x = xs(&slots, &picked);
    close(x[0], -0.6, 1e-6);
    close(x[1], 0.6, 1e-6);
}

#[test]
fn an_anchor_holds_the_mode_being_executed_unless_the_evidence_is_clear() {
    let g = line();
    let mut picked = [0u8; 2];
    // The new chunk slightly prefers right; the executed action is on the left.
    let slots = modes_of(&[(4.5, 5.0), (4.5, 5.0)]);
    let left = Some([-0.6, 0.0, 0.0]);
    choose(&g, &slots, 0.3, left, &mut picked).unwrap();
    assert!(xs(&slots, &picked).iter().all(|&x| x < 0.0));
    choose(&g, &slots, 0.3, None, &mut picked).unwrap();
    assert!(xs(&slots, &picked).iter().all(|&x| x > 0.0));
    // Clear evidence (30 logits) outweighs the jump (1.44 / 0.18 = 8).
    let slots = modes_of(&[(-25.0, 5.0), (-25.0, 5.0)]);
    choose(&g, &slots, 0.3, left, &mut picked).unwrap();
    assert!(xs(&slots, &picked).iter().all(|&x| x > 0.0));
}

#[test]
fn choose_rejects_mismatched_or_empty_inputs() {
    let g = line();
    let slots = modes_of(&[(1.0, 0.0), (1.0, 0.0)]);
    assert!(matches!(
        choose(&g, &slots, 0.2, None, &mut [0u8; 3]),
        Err(Error::Length {
            what: actionmap_core::error::What::Output,
            ..
        })
    ));
    let empty = [slots[0], Modes::EMPTY];
    assert!(matches!(
        choose(&g, &empty, 0.2, None, &mut [0u8; 2]),
        Err(Error::Length { actual: 1, .. })
    ));
    // A subnormal S never turns a zero jump into NaN.
    let mut picked = [9u8; 2];
    choose(&g, &slots, 1e-30, None, &mut picked).unwrap();
    assert_eq!(picked, [0, 0]);
    assert!(choose(&g, &[], 0.2, None, &mut []).is_ok());
}

/// A 1-D `x g` head: translation on 21 bins (y, z single), one gripper logit, norm [-1, 1].
fn spec(chunk: usize, decoder: Decoder) -> HeadSpec {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .trans_grid(line())
        .norm([
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::IDENTITY,
        ])
        .pad(0.0)
        .chunk(chunk)
        .input_dim(3)
        .widths(4, 1, 4, 0)
        .decoder(decoder)
        .build()
        .unwrap()
}

fn chain(carry: Carry) -> Decoder {
    Decoder::Chain(ChainParams {
        modes: mode_params(),
        smooth: 0.2,
        carry,
    })
}

/// A frame of `slots` two-mode slots, gripper logit 1 (closed) each.
fn frame(spec: &HeadSpec, slots: &[(f32, f32)]) -> Vec<f32> {
    let mut f = Vec::new();
    for &(l, r) in slots {
        f.extend(two_modes(l, r));
    }
    f.extend(std::iter::repeat_n(1.0, slots.len()));
    assert_eq!(f.len(), ChunkLogits::frame_len(spec, slots.len()));
    f
}

#[test]
fn decode_chunk_chains_carries_and_falls_back_per_slot() {
    let slots = [(5.0, 4.0), (4.8, 5.0), (5.0, 4.9)];
    let s = spec(3, chain(Carry::Mode));
    let f = frame(&s, &slots);
    let chunk = ChunkLogits::from_frame(&s, &f, 3).unwrap();
    let mut top = TopK::<64, 64>::new();
    let mut out = [Action::default(); 3];
    let x = |a: &[Action]| a.iter().map(|a| a.as_slice()[0]).collect::<Vec<f32>>();

    let chained = x(s
        .decode_chunk(&s.decoder, &chunk, None, &mut top, &mut out)
        .unwrap());
    assert!(
        chained.iter().all(|&v| (v + 0.6).abs() < 1e-3),
        "{chained:?}"
    );
    // Each action keeps its slot's gripper readout.
    assert!(out
        .iter()
        .all(|a| a.gripper.unwrap().closed && a.as_slice()[3] == 1.0));

    // Anchored on the right, the whole chunk stays right; the anchor comes from robot units.
    let right = s.anchor(&[0.6, 0.0, 0.0, 1.0]).unwrap();
    assert_eq!(right.trans, [0.6, 0.0, 0.0]);
    let carried = x(s
        .decode_chunk(&s.decoder, &chunk, Some(&right), &mut top, &mut out)
        .unwrap());
    assert!(
        carried.iter().all(|&v| (v - 0.6).abs() < 1e-3),
        "{carried:?}"
    );
    // Without a carry the anchor is ignored.
    let off = chain(Carry::Off);
    assert_eq!(
        x(
            s.decode_chunk(&off, &chunk, Some(&right), &mut top, &mut out)
                .unwrap()
        ),
        chained
    );

    // Per-slot decoders decode slot by slot, as decode_action does.
    let mode = Decoder::Mode(mode_params());
    let per_slot = x(s
        .decode_chunk(&mode, &chunk, Some(&right), &mut top, &mut out)
        .unwrap());
    for (t, v) in per_slot.iter().enumerate() {
        let a = s
            .decode_action(&mode, chunk.slot(t).unwrap(), &mut top)
            .unwrap();
        assert_eq!(a.as_slice()[0], *v);
    }
    assert!(per_slot[1] > 0.0 && per_slot[0] < 0.0);
    // A chain decoder on one slot alone is the mode-seeking decoder.
    let one = s
        .decode_action(&s.decoder, chunk.slot(1).unwrap(), &mut top)
        .unwrap();
    assert_eq!(one.as_slice()[0], per_slot[1]);

    assert!(matches!(
        s.decode_chunk(
            &s.decoder,
            &chunk,
            None,
            &mut top,
            &mut [Action::default(); 2]
        ),
        Err(Error::Length {
            expected: 3,
            actual: 2,
            ..
        })
    ));
}

#[test]
fn a_chunk_longer_than_the_chain_holds_is_refused() {
    let s = spec(MAX_SLOTS + 1, chain(Carry::Off));
    let f = frame(&s, &vec![(1.0, 0.0); MAX_SLOTS + 1]);
    let chunk = ChunkLogits::from_frame(&s, &f, MAX_SLOTS + 1).unwrap();
    let mut out = vec![Action::default(); MAX_SLOTS + 1];
    assert!(matches!(
        s.decode_chunk(
            &s.decoder,
            &chunk,
            None,
            &mut TopK::<64, 64>::new(),
            &mut out
        ),
        Err(Error::TooLarge {
            limit: MAX_SLOTS,
            ..
        })
    ));
}

#[test]
fn product_of_experts_multiplies_the_distributions() {
    let prev = [0.0f32, 1.0, 2.0];
    let mut new = [2.0f32, 1.0, 1.0];
    product_of_experts(&prev, &mut new, Exp::Exact).unwrap();
    // p = softmax(prev) * softmax(new), renormalized: proportional to e^(prev + new).
    let want: Vec<f32> = [2.0f32, 2.0, 3.0].iter().map(|v| v.exp()).collect();
    let (sw, sn) = (
        want.iter().sum::<f32>(),
        new.iter().map(|v| v.exp()).sum::<f32>(),
    );
    for (n, w) in new.iter().zip(&want) {
        close(n.exp() / sn, w / sw, 1e-6);
    }
    assert!(new.iter().all(|v| *v <= 0.0));
    // Finite extremes stay finite.
    let mut huge = [f32::MAX, -f32::MAX];
    product_of_experts(&[-f32::MAX, f32::MAX], &mut huge, Exp::Exact).unwrap();
    assert!(huge.iter().all(|v| v.is_finite()), "{huge:?}");
    assert!(matches!(
        product_of_experts(&[0.0, f32::NAN], &mut [0.0, 0.0], Exp::Exact),
        Err(Error::NonFinite { index: 1, .. })
    ));
    assert!(matches!(
        product_of_experts(&[0.0], &mut [0.0, 0.0], Exp::Exact),
        Err(Error::Length { .. })
    ));
}

#[test]
fn ensemble_chunk_pairs_the_same_future_step() {
    // Two slots of 2 bins and one gripper logit; offset 1: new slot 0 meets previous slot 1.
    let prev_t = [0.0f32, 0.0, 5.0, 0.0];
    let prev_g = [0.0f32, 2.0];
    let mut new_t = [0.0f32, 0.0, 0.0, 3.0];
    let mut new_g = [1.0f32, -1.0];
    ensemble_chunk(
        [2, 0, 1],
        [&prev_t, &[], &prev_g],
        [&mut new_t, &mut [], &mut new_g],
        1,
        Exp::Exact,
    )
    .unwrap();
    // Slot 0 now leans to bin 0 by 5 logits; slot 1 (no partner) is unchanged.
    close(new_t[0] - new_t[1], 5.0, 1e-5);
    assert_eq!(&new_t[2..], &[0.0, 3.0]);
    // The gripper's log-odds add: 1 + 2.
    assert_eq!(new_g, [3.0, -1.0]);
}
