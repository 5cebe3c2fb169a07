#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Behaviour of the controller's safety functions, one scenario each.

use actionmap_controller::{
    Chunk, Config, Controller, Event, Field, Frame, HoldReason, Mode, Msg, Output, Payload,
    QueueLink, Reject, Step,
};
use actionmap_core::{synth, HeadSpec};
use heapless::spsc::Queue;

fn chunk(seq: u32, obs: u64, dx: f32, conf: f32, grip: bool) -> Chunk {
    let mut c = Chunk::new(seq, obs);
    for _ in 0..8 {
        c.push(Step::translation([dx, 0.0, 0.0], Some(grip), conf))
            .unwrap();
    }
    c
}

/// Runs `ticks` ticks, sending `msgs[i] = (tick, chunk)` at their ticks.
fn run(cfg: Config, msgs: Vec<(u64, Chunk)>, ticks: u64) -> Vec<Output> {
    let mut inbox = Queue::<Msg<'_>, 8>::new();
    let mut returns = Queue::<&mut [f32], 4>::new();
    let (mut tx, rx) = inbox.split();
    let (back, _) = returns.split();
    let mut link = QueueLink::new(rx, back);
    let spec = HeadSpec::example().unwrap();
    let mut ctl: Controller<'_, '_> = Controller::new(cfg, spec, None, &mut [], [0.0; 6]).unwrap();
    let mut msgs = msgs.into_iter().peekable();
    (0..ticks)
        .map(|now| {
            while let Some((_, c)) = msgs.next_if(|(t, _)| *t == now) {
                tx.enqueue(Msg::Chunk(c)).unwrap();
            }
            ctl.tick(now, &mut link)
        })
        .collect()
}

fn events(outs: &[Output]) -> Vec<(u64, Event)> {
    outs.iter()
        .flat_map(|o| o.events.iter().map(move |e| (o.tick, *e)))
        .collect()
}

#[test]
fn watchdog_holds_when_chunks_stop() {
    let cfg = Config::default();
    let outs = run(cfg, vec![(0, chunk(1, 0, 0.001, 0.9, false))], 600);
    let ev = events(&outs);
    // The 8-step chunk covers 400 ticks; the 200-tick watchdog fires first.
    assert_eq!(
        ev,
        vec![(
            201,
            Event::Hold {
                reason: HoldReason::Watchdog,
                seq: 1
            }
        )]
    );
    assert_eq!(outs[599].mode, Mode::Holding(HoldReason::Watchdog));
    assert!(
        outs[599].velocity.iter().all(|v| *v == 0.0),
        "comes to rest"
    );
}

#[test]
fn exhausted_chunk_holds_before_a_long_watchdog() {
    let cfg = Config {
        watchdog_ticks: 10_000,
        ..Config::default()
    };
    let outs = run(cfg, vec![(0, chunk(1, 0, 0.001, 0.9, false))], 500);
    assert_eq!(
        events(&outs),
        vec![(
            400,
            Event::Hold {
                reason: HoldReason::Exhausted,
                seq: 1
            }
        )]
    );
}

#[test]
fn stale_future_out_of_order_and_non_finite_chunks_are_rejected() {
    let cfg = Config::default();
    let mut nan = chunk(5, 60, 0.001, 0.9, false);
    nan.steps[3].delta[2] = f32::NAN;
    let msgs = vec![
        (50, chunk(2, 50, 0.001, 0.9, false)),
        (60, chunk(2, 60, 0.001, 0.9, false)),
        (60, chunk(3, 70, 0.001, 0.9, false)),
        (60, chunk(4, 0, 0.001, 0.9, false)),
        (60, nan),
        (61, chunk(6, 61, 5.0, 0.9, false)),
        (450, chunk(7, 10, 0.001, 0.9, false)),
    ];
    let ev = events(&run(cfg, msgs, 470));
    let rejected: Vec<Reject> = ev
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Rejected { reason, .. } => Some(*reason),
            _ => None,
        })
        .collect();
    assert_eq!(
        rejected,
        vec![
            Reject::OutOfOrder { seq: 2, last: 2 },
            Reject::FromFuture {
                obs_tick: 70,
                now: 60
            },
            Reject::NonFinite {
                step: 3,
                field: Field::Axis(2)
            },
            Reject::TooLarge {
                step: 0,
                field: Field::Axis(0),
                value: 5.0,
                limit: 0.1
            },
            Reject::Stale {
                age: 440,
                horizon: 400
            },
        ]
    );
    // Chunk 4 was old but not stale: accepted at its step 1.
    assert!(ev
        .iter()
        .all(|(_, e)| !matches!(e, Event::Rejected { seq: 4, .. })));
}

#[test]
fn low_confidence_slows_down_or_holds() {
    let cfg = Config::default();
    let fast = run(cfg, vec![(0, chunk(1, 0, 0.002, 0.9, false))], 150);
    let slow = run(cfg, vec![(0, chunk(1, 0, 0.002, 0.05, false))], 150);
    let held = run(cfg, vec![(0, chunk(1, 0, 0.002, 0.005, false))], 150);
    let x = |o: &[Output]| o[149].setpoint[0];
    assert!(x(&slow) > 0.3 * x(&fast) && x(&slow) < 0.7 * x(&fast));
    assert_eq!(x(&held), 0.0);
    assert!(matches!(
        events(&slow)[..],
        [(
            0,
            Event::SlowDown {
                seq: 1,
                step: 0,
                ..
            }
        )]
    ));
    assert!(matches!(
        events(&held)[..],
        [(
            0,
            Event::LowConfidence {
                seq: 1,
                step: 0,
                ..
            }
        )]
    ));
    assert_eq!(held[149].mode, Mode::Holding(HoldReason::LowConfidence));
}

#[test]
fn gripper_flicker_is_debounced() {
    let cfg = Config::default();
    // Closed requested for 10 ticks only, then open again: a bounce, never commanded.
    let msgs = vec![
        (0, chunk(1, 0, 0.0, 0.9, true)),
        (10, chunk(2, 10, 0.0, 0.9, false)),
        (100, chunk(3, 100, 0.0, 0.9, true)),
    ];
    let outs = run(cfg, msgs, 200);
    assert!(outs[..129].iter().all(|o| !o.gripper_closed));
    assert!(outs[129].gripper_closed && outs[129].gripper == 1.0);
    assert!(matches!(
        events(&outs)[..],
        [(
            10,
            Event::GripperBounce {
                requested_closed: true,
                ticks: 10
            }
        )]
    ));
}

#[test]
fn logits_frames_are_decoded_over_ticks_and_bad_ones_reported() {
    let spec = HeadSpec::example().unwrap();
    let (nt, n) = (spec.trans_bins(), spec.chunk());
    let mut good = vec![0.0f32; n * (nt + 1)];
    let mut rng = synth::Rng::new(3);
    for t in 0..n {
        synth::blob_logits(
            &spec.trans_grid,
            [0.05, 0.0, 0.0],
            0.05,
            0.01,
            &mut rng,
            &mut good[t * nt..(t + 1) * nt],
        )
        .unwrap();
    }
    let mut bad = good.clone();
    bad[nt + 5] = f32::NAN;
    let mut short = vec![0.0f32; 3];
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 4>::new();
    let (mut tx, rx) = inbox.split();
    let (back, mut free) = returns.split();
    let mut link = QueueLink::new(rx, back);
    // The example head's grid is coarse (8 bins over [-1.2, 1.2]): allow its decoded steps.
    let cfg = Config {
        max_step: [0.5; 6],
        units_per_tick: 1,
        ..Config::default()
    };
    let mut ctl: Controller<'_, '_> = Controller::new(cfg, spec, None, &mut [], [0.0; 6]).unwrap();
    tx.enqueue(Msg::Frame(Frame {
        seq: 1,
        obs_tick: 0,
        payload: Payload::Logits,
        data: &mut good,
    }))
    .unwrap();
    let outs: Vec<Output> = (0..10).map(|now| ctl.tick(now, &mut link)).collect();
    // Two slots of 512 bins, five units each (the top-k pass's chunk maxima, its ranking, its
    // visits, the point, then the confidence's 512 bins), one unit per tick.
    let mut want = [None; 10];
    want[9] = Some(1);
    assert_eq!(outs.iter().map(|o| o.accepted).collect::<Vec<_>>(), want);
    assert!(ctl.plan_chunk().unwrap().steps[0].delta[0] > 0.0);
    assert_eq!(free.dequeue().map(|b| b.len()), Some(n * (nt + 1)));
    tx.enqueue(Msg::Frame(Frame {
        seq: 2,
        obs_tick: 10,
        payload: Payload::Logits,
        data: &mut bad,
    }))
    .unwrap();
    tx.enqueue(Msg::Frame(Frame {
        seq: 3,
        obs_tick: 10,
        payload: Payload::Features,
        data: &mut short,
    }))
    .unwrap();
    let out = ctl.tick(10, &mut link);
    assert_eq!(
        out.events.as_slice(),
        [
            Event::Superseded { seq: 2 },
            Event::Rejected {
                seq: 3,
                reason: Reject::NoHead
            },
        ]
    );
    assert_eq!(free.dequeue().map(|b| b.len()), Some(n * (nt + 1)));
    assert_eq!(free.dequeue().map(|b| b.len()), Some(3));
}

#[test]
fn same_inputs_give_a_bit_identical_trajectory() {
    let msgs = || {
        (0..10)
            .map(|i| {
                (
                    i * 100,
                    chunk(
                        i as u32 + 1,
                        i * 100,
                        0.003 * (i as f32).sin(),
                        0.5,
                        i % 3 == 0,
                    ),
                )
            })
            .collect()
    };
    let bits = |o: Vec<Output>| {
        o.iter()
            .flat_map(|o| o.setpoint.map(f32::to_bits))
            .collect::<Vec<u32>>()
    };
    assert_eq!(
        bits(run(Config::default(), msgs(), 1200)),
        bits(run(Config::default(), msgs(), 1200))
    );
}
