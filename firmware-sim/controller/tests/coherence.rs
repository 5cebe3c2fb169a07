#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! The temporally coherent decoder in the control loop: a bounded unit per tick, and the carry
//! across chunks, which keeps the mode being executed unless the new chunk clearly overrules it.

use actionmap_controller::{Config, Controller, Error, Frame, Msg, Payload, QueueLink};
use actionmap_core::spec::HeadKind;
use actionmap_core::{synth, ActionLayout, AxisNorm, Decoder, HeadSpec};
use heapless::spsc::Queue;

const SLOTS: usize = 4;

/// `xyz g`, a 16x16x4 translation grid over [-1.2, 1.2], deltas of at most 0.01 per step.
fn spec() -> HeadSpec {
    let n = AxisNorm::new(-0.01, 0.01).unwrap();
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .norm([n, n, n, AxisNorm::IDENTITY])
        .trans_shape([16, 16, 4])
        .chunk(SLOTS)
        .build()
        .unwrap()
}

/// A logits frame: every slot has a blob at y = +0.6 (left) and one at y = -0.6 (right), the
/// right one `right` logits stronger; gripper open.
fn frame(spec: &HeadSpec, right: f32) -> Vec<f32> {
    let g = &spec.trans_grid;
    let nt = spec.trans_bins();
    let mut out = vec![-1.0f32; SLOTS * (nt + 1)];
    let (mut l, mut r) = (vec![0.0f32; nt], vec![0.0f32; nt]);
    let mut rng = synth::Rng::new(7);
    synth::blob_logits(g, [0.5, 0.6, 0.0], 0.12, 0.0, &mut rng, &mut l).unwrap();
    synth::blob_logits(g, [0.5, -0.6, 0.0], 0.12, 0.0, &mut rng, &mut r).unwrap();
    for t in 0..SLOTS {
        for (i, o) in out[t * nt..(t + 1) * nt].iter_mut().enumerate() {
            *o = l[i].exp().max((r[i] + right).exp()).max(1e-30).ln();
        }
    }
    out
}

/// Sends frames (`right`) at ticks 0, 100, 200 observed at those ticks; returns the sign of the
/// planned y motion after each is accepted and the ticks they were accepted at.
fn run(decoder: &str, rights: [f32; 3]) -> (Vec<f32>, Vec<u64>) {
    let s = spec();
    let mut frames: Vec<Vec<f32>> = rights.iter().map(|&r| frame(&s, r)).collect();
    let cfg = Config {
        decoder: Some(decoder.parse().unwrap()),
        units_per_tick: 1,
        ..Config::default()
    };
    let mut ctl: Controller<'_, '_, 64, 256> =
        Controller::new(cfg, s, None, &mut [], [0.0; 6]).unwrap();
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 4>::new();
    let (mut tx, rx) = inbox.split();
    let (back, _) = returns.split();
    let mut link = QueueLink::new(rx, back);
    let mut pending = frames.iter_mut().enumerate();
    let (mut ys, mut at) = (Vec::new(), Vec::new());
    for now in 0..300u64 {
        if now % 100 == 0 {
            if let Some((i, data)) = pending.next() {
                let f = Frame {
                    seq: i as u32 + 1,
                    obs_tick: now,
                    payload: Payload::Logits,
                    data: data.as_mut_slice(),
                };
                tx.enqueue(Msg::Frame(f)).unwrap();
            }
        }
        let out = ctl.tick(now, &mut link);
        assert!(
            ctl.stats().decode_units <= ctl.stats().ticks,
            "one unit per tick at most"
        );
        if out.accepted.is_some() {
            let steps = &ctl.plan_chunk().unwrap().steps;
            let y = steps[0].delta[1];
            assert!(
                steps.iter().all(|s| s.delta[1].signum() == y.signum()),
                "{steps:?}"
            );
            ys.push(y.signum());
            at.push(now);
        }
    }
    (ys, at)
}

#[test]
fn a_chunk_is_chosen_in_one_more_unit_after_its_slots() {
    // Per slot of 1024 bins: the top-k pass's chunk maxima, its ranking, its visits, the
    // modes, the confidence's two units of 512 bins; then the chain's choice: 4 * 6 + 1
    // units, one per tick, so the chunk is accepted on tick 24.
    let (_, at) = run("chain:64:0.3:0.2:1.0:carry", [-1.0, -1.0, -1.0]);
    assert_eq!(at, [24, 124, 224]);
    let (_, at) = run("mode:64:0.3:1.0", [-1.0, -1.0, -1.0]);
    assert_eq!(at, [23, 123, 223]);
}

#[test]
fn the_carry_keeps_the_executed_mode_until_the_evidence_is_clear() {
    // The first chunk prefers left; the second slightly prefers right; the third by far.
    let rights = [-1.0, 0.5, 12.0];
    let (carry, _) = run("chain:64:0.3:0.2:1.0:carry", rights);
    assert_eq!(carry, [1.0, 1.0, -1.0]);
    // Without the carry, the chain and the mode-seeking decoder follow each chunk's evidence.
    let (chain, _) = run("chain:64:0.3:0.2:1.0", rights);
    assert_eq!(chain, [1.0, -1.0, -1.0]);
    let (mode, _) = run("mode:64:0.3:1.0", rights);
    assert_eq!(mode, [1.0, -1.0, -1.0]);
}

#[test]
fn an_ensemble_or_a_k_beyond_the_scratch_is_refused_at_start_up() {
    let build = |d: &str| {
        let cfg = Config {
            decoder: Some(d.parse::<Decoder>().unwrap()),
            ..Config::default()
        };
        Controller::<'_, '_, 16, 256>::new(cfg, spec(), None, &mut [], [0.0; 6]).map(|_| ())
    };
    assert!(matches!(
        build("chain:16:0.3:0.2:ensemble"),
        Err(Error::Unsupported(_))
    ));
    assert!(matches!(
        build("chain:64:0.3:0.2:carry"),
        Err(Error::TopK { k: 64, max: 16 })
    ));
    assert!(build("chain:16:0.3:0.2:carry").is_ok());
}
