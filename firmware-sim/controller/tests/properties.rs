#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Property tests: whatever arrives (NaN, huge, stale, future, out-of-order, missing chunks,
//! malformed or non-finite frames), the setpoint never leaves the workspace box and never
//! exceeds the velocity or acceleration limits.

use actionmap_controller::{
    Chunk, Config, Controller, Frame, Limiter, Limits, Msg, Output, Payload, QueueLink, Step, AXES,
};
use actionmap_core::HeadSpec;
use heapless::spsc::Queue;
use proptest::prelude::*;

/// Relative slack for f32 rounding in the limit checks.
const SLACK: f32 = 1e-4;

/// Checks one tick's setpoint against the box and the rate limits, given the previous two.
fn check(limits: &Limits, hz: f32, prev: &[[f32; AXES]; 2], now: &[f32; AXES]) {
    let dt = 1.0 / hz;
    for a in 0..AXES {
        let x = now[a];
        assert!(x.is_finite(), "axis {a}: setpoint {x}");
        assert!(
            x >= limits.lo[a] && x <= limits.hi[a],
            "axis {a}: {x} outside [{}, {}]",
            limits.lo[a],
            limits.hi[a]
        );
        let d = x - prev[1][a];
        let d_prev = prev[1][a] - prev[0][a];
        let vmax = limits.max_vel[a] * dt;
        let amax = limits.max_acc[a] * dt * dt;
        let scale = 1.0 + limits.hi[a].abs().max(limits.lo[a].abs());
        assert!(
            d.abs() <= vmax * (1.0 + SLACK) + 1e-6 * scale * f32::EPSILON.sqrt(),
            "axis {a}: step {d} > {vmax}"
        );
        assert!(
            (d - d_prev).abs() <= amax * (1.0 + SLACK) + 4.0 * scale * f32::EPSILON,
            "axis {a}: change {} > {amax}",
            (d - d_prev).abs()
        );
    }
}

/// Values that stress the checks: ordinary deltas, NaN, infinities, huge and tiny numbers.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -0.08f32..0.08,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => prop_oneof![Just(1e30f32), Just(-1e30), Just(f32::MAX), Just(1e-40)],
    ]
}

fn step() -> impl Strategy<Value = Step> {
    (
        prop::array::uniform6(value()),
        prop::option::of(any::<bool>()),
        prop_oneof![4 => 0.0f32..1.0, 1 => value()],
    )
        .prop_map(|(delta, gripper, confidence)| Step {
            delta,
            gripper,
            confidence,
        })
}

/// What the policy side does at one tick.
#[derive(Debug, Clone)]
enum Event {
    /// Nothing arrives (missing chunks).
    Nothing,
    /// A decoded chunk, with a sequence offset (negative: out of order) and an observation age
    /// (large: stale; negative: from the future).
    Chunk {
        seq_step: i8,
        age: i32,
        steps: Vec<Step>,
    },
    /// A logits frame: random logits (possibly non-finite), possibly the wrong length.
    Logits { values: Vec<f32>, wrong_len: bool },
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        20 => Just(Event::Nothing),
        3 => (-2i8..4, prop_oneof![4 => 0i32..120, 1 => -50i32..2000], prop::collection::vec(step(), 0..12))
            .prop_map(|(seq_step, age, steps)| Event::Chunk { seq_step, age, steps }),
        1 => (prop::collection::vec(prop_oneof![8 => -4.0f32..8.0, 1 => value()], 8), any::<bool>())
            .prop_map(|(values, wrong_len)| Event::Logits { values, wrong_len }),
    ]
}

fn run(cfg: Config, events: &[Event], start: [f32; AXES]) -> Vec<Output> {
    let spec = HeadSpec::example().unwrap();
    let frame_len = spec.chunk() * (spec.trans_bins() + spec.grip_bins());
    let mut pool: Vec<Vec<f32>> = (0..2).map(|_| vec![0.0; frame_len + 1]).collect();
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 4>::new();
    let (mut tx, rx) = inbox.split();
    let (back, mut free_rx) = returns.split();
    let mut free: Vec<&mut [f32]> = pool.iter_mut().map(|v| v.as_mut_slice()).collect();
    let mut link = QueueLink::new(rx, back);
    let mut ctl: Controller<'_, '_> = Controller::new(cfg, spec, None, &mut [], start).unwrap();
    let mut seq: i64 = 1;
    let mut out = Vec::new();
    for (now, e) in events.iter().enumerate() {
        let now = now as u64;
        while let Some(b) = free_rx.dequeue() {
            free.push(b);
        }
        match e {
            Event::Nothing => {}
            Event::Chunk {
                seq_step,
                age,
                steps,
            } => {
                seq = (seq + i64::from(*seq_step)).max(0);
                let obs = (now as i64 - i64::from(*age)).max(0) as u64;
                let mut c = Chunk::new(seq as u32, obs);
                for s in steps {
                    c.push(*s).unwrap();
                }
                let _ = tx.enqueue(Msg::Chunk(c));
            }
            Event::Logits { values, wrong_len } => {
                if let Some(buf) = free.pop() {
                    let n = if *wrong_len { buf.len() } else { frame_len };
                    let buf = &mut buf[..n];
                    for (i, v) in buf.iter_mut().enumerate() {
                        *v = values[i % values.len()] * ((i * 7919 % 13) as f32 / 6.0 - 1.0);
                    }
                    seq += 1;
                    let f = Frame {
                        seq: seq as u32,
                        obs_tick: now,
                        payload: Payload::Logits,
                        data: buf,
                    };
                    if let Err(Msg::Frame(f)) = tx.enqueue(Msg::Frame(f)) {
                        free.push(f.data);
                    }
                }
            }
        }
        out.push(ctl.tick(now, &mut link));
    }
    assert_eq!(link.lost(), 0);
    out
}

fn assert_safe(cfg: &Config, start: [f32; AXES], outs: &[Output]) {
    let mut prev = [start, start];
    for o in outs {
        check(&cfg.limits, cfg.tick_hz, &prev, &o.setpoint);
        prev = [prev[1], o.setpoint];
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn setpoints_respect_limits_for_any_stream(
        events in prop::collection::vec(event(), 1..1500),
        start in prop::array::uniform3(-0.45f32..0.45),
        tight in any::<bool>(),
    ) {
        // Larger steps and a small box make the walls and the limits bind often.
        let mut cfg = Config { max_step: [1e3; AXES], step_ticks: 10, ..Config::default() };
        if tight {
            cfg.limits.lo = [-0.5, -0.5, -0.3, -0.05, -0.05, -0.05];
            cfg.limits.hi = [0.5, 0.5, 0.3, 0.05, 0.05, 0.05];
            cfg.limits.max_acc = [3.0; AXES];
        }
        let start = [start[0], start[1], start[2] * 0.6, 0.0, 0.0, 0.0];
        let outs = run(cfg, &events, start);
        assert_safe(&cfg, start, &outs);
    }

    #[test]
    fn limiter_alone_respects_limits_for_any_targets(
        targets in prop::collection::vec(prop::array::uniform6(prop_oneof![
            5 => -2.0f32..2.0, 1 => value(),
        ]), 1..400),
        hold in prop::collection::vec(any::<bool>(), 400),
    ) {
        let limits = Limits::default();
        let start = [0.0; AXES];
        let mut lim = Limiter::new(&limits, 1000.0, start).unwrap();
        let mut prev = [start, start];
        for (i, t) in targets.iter().enumerate() {
            // Each target is held for a while, so the setpoint reaches walls and references.
            for _ in 0..20 {
                lim.step(if hold[i % hold.len()] { None } else { Some(t) });
                let p = lim.position();
                check(&limits, 1000.0, &prev, &p);
                prev = [prev[1], p];
            }
        }
    }
}
