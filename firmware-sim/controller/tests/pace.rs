#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! `Pace::Spread` against `Pace::Fixed`: the same frames give the same chunks; only the ticks
//! they are accepted in move, each frame decoded within its ticks, never more units in a tick
//! than the cap, and no more than the even share once a frame's unit count is known.

use actionmap_controller::{
    Chunk, Config, Controller, Error, Event, Frame, Msg, Pace, Payload, QueueLink, UnitSize,
};
use actionmap_core::{synth, ActionLayout, AxisNorm, HeadKind, HeadSpec, InputMode};
use heapless::spsc::Queue;

/// `xyz g`, a 16x16x8 translation grid, 4 slots.
fn spec() -> HeadSpec {
    spec_of([16, 16, 8])
}

/// `xyz g`, a translation grid of `shape`, 4 slots.
fn spec_of(shape: [usize; 3]) -> HeadSpec {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .norm(
            [AxisNorm::new(-0.01, 0.01).unwrap(); 3]
                .into_iter()
                .chain([AxisNorm::IDENTITY]),
        )
        .trans_shape(shape)
        .chunk(4)
        .input(InputMode::PerObservation)
        .input_dim(1)
        .widths(1, 0, 1, 0)
        .build()
        .unwrap()
}

/// `n` logits frames of `spec`, each slot a noisy blob somewhere else.
fn frames(spec: &HeadSpec, n: usize) -> Vec<Vec<f32>> {
    let (nt, t) = (spec.trans_bins(), spec.chunk());
    let mut rng = synth::Rng::new(7);
    (0..n)
        .map(|f| {
            let mut data = vec![0.0f32; t * (nt + 1)];
            for s in 0..t {
                let x = 0.4 * ((f * t + s) as f32 * 0.7).sin();
                let out = &mut data[s * nt..(s + 1) * nt];
                synth::blob_logits(
                    &spec.trans_grid,
                    [x, -0.5 * x, 0.2],
                    0.15,
                    0.3,
                    &mut rng,
                    out,
                )
                .unwrap();
                data[t * nt + s] = if f % 2 == 0 { 3.0 } else { -3.0 };
            }
            data
        })
        .collect()
}

/// What a run saw: per tick the units run; per accepted frame its tick and chunk.
struct Run {
    units: Vec<u32>,
    /// Of each tick's units, the top-k decode's.
    topk: Vec<u32>,
    accepted: Vec<(u64, Option<Chunk>)>,
    late: u64,
    /// Ticks the clock cut short.
    cuts: u64,
}

/// Sends frame `i` at tick `i * period` (its observation tick) and runs `ticks` ticks.
fn run(cfg: Config, data: &mut [Vec<f32>], period: u64, ticks: u64) -> Run {
    run_on(spec(), cfg, data, period, ticks, None)
}

/// [`run`] on frames of `spec`; with `clock`, [`Controller::tick_until`] under a clock that runs
/// out after that many units of a tick.
fn run_on(
    spec: HeadSpec,
    cfg: Config,
    data: &mut [Vec<f32>],
    period: u64,
    ticks: u64,
    clock: Option<u32>,
) -> Run {
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 4>::new();
    let (mut tx, rx) = inbox.split();
    let (back, mut free) = returns.split();
    let mut link = QueueLink::new(rx, back);
    let mut ctl: Controller<'_, '_> = Controller::new(cfg, spec, None, &mut [], [0.0; 6]).unwrap();
    let mut bufs = data.iter_mut().enumerate();
    let mut run = Run {
        units: Vec::new(),
        topk: Vec::new(),
        accepted: Vec::new(),
        late: 0,
        cuts: 0,
    };
    for now in 0..ticks {
        if now % period == 0 {
            if let Some((i, d)) = bufs.next() {
                let frame = Frame {
                    seq: i as u32 + 1,
                    obs_tick: now,
                    payload: Payload::Logits,
                    data: d,
                };
                tx.enqueue(Msg::Frame(frame)).unwrap();
            }
        }
        let (before, topk) = (ctl.stats().decode_units, ctl.stats().topk_units);
        let out = match clock {
            Some(units) => {
                let mut ran = 0;
                ctl.tick_until(now, &mut link, || {
                    ran += 1;
                    ran >= units
                })
            }
            None => ctl.tick(now, &mut link),
        };
        // A frame superseded or refused would mean the pace lost it (low confidence is the
        // flat frame's own).
        for e in &out.events {
            assert!(
                !matches!(e, Event::Superseded { .. } | Event::Rejected { .. }),
                "{now}: {e:?}"
            );
        }
        run.units.push((ctl.stats().decode_units - before) as u32);
        run.topk.push((ctl.stats().topk_units - topk) as u32);
        if out.accepted.is_some() {
            // The plan, unless the gate dropped it at once.
            run.accepted.push((now, ctl.plan_chunk().cloned()));
        }
        while free.dequeue().is_some() {}
    }
    run.late = ctl.stats().late_decodes;
    run.cuts = ctl.stats().time_cuts;
    run
}

fn config(pace: Pace, cap: u8, unit: UnitSize) -> Config {
    Config {
        units_per_tick: cap,
        pace,
        unit,
        // The coarse test grid makes large normalized steps: allow them.
        max_step: [1.0; 6],
        ..Config::default()
    }
}

#[test]
fn spread_frames_decode_to_the_fixed_chunks_within_their_ticks_under_the_cap() {
    let (period, budget, cap) = (50u64, 12u32, 8u8);
    // The M7's unit sizes and the host simulator's (all top-k visits in one unit).
    for unit in [
        UnitSize::default(),
        UnitSize {
            decode_bins: 4096,
            ..UnitSize::default()
        },
    ] {
        let n = 10;
        let fixed = run(
            config(Pace::Fixed, cap, unit),
            &mut frames(&spec(), n),
            period,
            period * n as u64,
        );
        let spread = run(
            config(spread(budget, 1), cap, unit),
            &mut frames(&spec(), n),
            period,
            period * n as u64,
        );
        assert_eq!(fixed.accepted.len(), n, "{unit:?}");
        assert_eq!(spread.accepted.len(), n, "{unit:?}");
        let per_frame = |r: &Run| -> Vec<u32> {
            (0..n)
                .map(|i| {
                    r.units[i * period as usize..(i + 1) * period as usize]
                        .iter()
                        .sum()
                })
                .collect()
        };
        let units = per_frame(&fixed);
        assert_eq!(units, per_frame(&spread), "the same work, {unit:?}");
        assert!(
            units[0] > 3 * u32::from(cap),
            "a frame spans ticks: {units:?}"
        );
        for (i, ((tf, cf), (ts, cs))) in fixed.accepted.iter().zip(&spread.accepted).enumerate() {
            // The same chunk, bit for bit; only its tick moves, later and within the budget.
            assert!(cf.is_some(), "frame {i}, {unit:?}");
            assert_eq!(cf, cs, "frame {i}, {unit:?}");
            let arrival = i as u64 * period;
            assert!(
                tf <= ts && *ts < arrival + u64::from(budget),
                "frame {i}: {tf} {ts}"
            );
            if i > 0 {
                // Spread to the tick before the reserve, not run early at the cap.
                assert_eq!(*ts, arrival + u64::from(budget) - 2, "frame {i}, {unit:?}");
            }
        }
        assert_eq!(spread.late, 0, "{unit:?}");
        assert!(fixed
            .units
            .iter()
            .chain(&spread.units)
            .all(|&u| u <= u32::from(cap)));
        // The first frame (no count yet) runs at the cap, as the fixed pace does; every later
        // one (taking the units the one before did) at most its even share over the budget's
        // ticks but the reserve, at least one unit a tick, and less than the cap.
        assert_eq!(spread.units[0], u32::from(cap));
        for i in 1..n {
            let share = units[i - 1].div_ceil(budget - 1);
            let ticks = &spread.units[i * period as usize..][..budget as usize];
            let most = *ticks.iter().max().unwrap();
            if units[i] == units[i - 1] {
                assert!(most <= share, "frame {i}: {ticks:?}, share {share}");
            }
            assert!(most < u32::from(cap), "frame {i}: {ticks:?}");
            let (spread_over, reserve) = ticks.split_at(budget as usize - 1);
            assert!(spread_over.iter().all(|&u| u > 0), "frame {i}: {ticks:?}");
            assert_eq!(reserve, [0], "frame {i}: {ticks:?}");
        }
    }
}

#[test]
fn weighted_decode_units_take_a_smaller_share_of_their_ticks() {
    // Counted at 3, a top-k decode unit takes three units of a tick's share: every tick of the
    // spread costs at most its share of the frame's weighted units (plus the last unit's
    // overshoot), where counted alike a tick of decode units would cost up to 3x a tick of
    // confidence units.
    let (period, budget, cap, w) = (50u64, 12u32, 8u8, 3u32);
    let n = 6;
    let unit = UnitSize::default();
    let fixed = run(
        config(Pace::Fixed, cap, unit),
        &mut frames(&spec(), n),
        period,
        300,
    );
    let alike = run(
        config(spread(budget, 1), cap, unit),
        &mut frames(&spec(), n),
        period,
        300,
    );
    let cfg = config(weighted(budget, 1, w as u8), cap, unit);
    let spread = run(cfg, &mut frames(&spec(), n), period, 300);
    let chunks = |r: &Run| r.accepted.iter().map(|a| a.1.clone()).collect::<Vec<_>>();
    assert_eq!(chunks(&spread).len(), n);
    assert_eq!(
        chunks(&spread),
        chunks(&fixed),
        "the same chunks, bit for bit"
    );
    assert_eq!(spread.late, 0);
    let cost = |r: &Run, t: usize| r.topk[t] * w + (r.units[t] - r.topk[t]);
    let frame = |i: usize| i * period as usize..i * period as usize + budget as usize;
    let (units, topk): (u32, u32) = (
        spread.units[frame(1)].iter().sum(),
        spread.topk[frame(1)].iter().sum(),
    );
    assert!(
        topk > 0 && topk < units,
        "{units} units, {topk} of the top-k"
    );
    let share = (topk * w + units - topk).div_ceil(budget - 1);
    for i in 1..n {
        let worst = frame(i).map(|t| cost(&spread, t)).max().unwrap();
        assert!(worst < share + w, "frame {i}: cost {worst}, share {share}");
        let (at, _) = spread.accepted[i];
        assert!(
            at <= (i * period as usize + budget as usize - 2) as u64,
            "frame {i}: {at}"
        );
        // Counted alike, some tick costs more than the weighted spread's worst.
        let alike_worst = frame(i).map(|t| cost(&alike, t)).max().unwrap();
        assert!(alike_worst > worst, "frame {i}: {alike_worst} vs {worst}");
    }
}

#[test]
fn a_clock_out_of_time_stops_a_ticks_units_until_the_reserve_tick_and_loses_no_frame() {
    let (period, budget, cap) = (50u64, 12u32, 8u8);
    let n = 6;
    let cfg = config(spread(budget, 1), cap, UnitSize::default());
    let free = run(cfg, &mut frames(&spec(), n), period, period * n as u64);
    assert_eq!(free.cuts, 0);
    for units in [1, 2] {
        let timed = run_on(
            spec(),
            cfg,
            &mut frames(&spec(), n),
            period,
            period * n as u64,
            Some(units),
        );
        let chunks = |r: &Run| r.accepted.iter().map(|a| a.1.clone()).collect::<Vec<_>>();
        assert_eq!(chunks(&timed).len(), n, "{units}");
        assert_eq!(
            chunks(&timed),
            chunks(&free),
            "the same chunks, bit for bit"
        );
        // Before its reserve tick a frame runs at most `units` units a tick, at least one;
        // from it on, the cap, unasked: each frame is decoded late, but long before the next
        // one arrives.
        for (t, &u) in timed.units.iter().enumerate() {
            let since = t as u64 % period;
            if since + 1 < u64::from(budget) {
                assert!((1..=units).contains(&u), "{units}: tick {t} ran {u}");
            } else {
                assert!(u <= u32::from(cap), "{units}: tick {t} ran {u}");
            }
        }
        assert!(timed.cuts > 0, "{units}");
        assert_eq!(timed.late, n as u64, "{units}");
        for (i, ((tf, _), (tt, _))) in free.accepted.iter().zip(&timed.accepted).enumerate() {
            let arrival = i as u64 * period;
            assert!(
                tf < tt && *tt < arrival + 2 * u64::from(budget),
                "frame {i}: {tf} {tt}"
            );
        }
        let total = |r: &Run| r.units.iter().sum::<u32>();
        assert_eq!(total(&timed), total(&free), "{units}: the same work");
    }
}

#[test]
fn a_frame_the_count_underestimates_catches_up_at_the_cap() {
    // Frame 2's slots each hold ten spikes in ten chunks of 256 logits, falling in height: its
    // top-k visits all ten (frame 1's blob, one or two), more units than frame 1 took; past
    // that count the controller runs the cap, in the budget's reserve tick.
    let (period, budget, cap) = (100u64, 40u32, 16u8);
    let spec = spec_of([32, 32, 16]);
    let mut data = frames(&spec, 2);
    let nt = spec.trans_bins();
    for s in 0..spec.chunk() {
        let slot = &mut data[1][s * nt..(s + 1) * nt];
        slot.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..10 {
            slot[c * 256 * 5 + 17] = 10.0 - c as f32;
        }
    }
    let cfg = config(spread(budget, 1), cap, UnitSize::default());
    let spread = run_on(spec, cfg, &mut data, period, 2 * period, None);
    let first: u32 = spread.units[..period as usize].iter().sum();
    let second = &spread.units[period as usize..];
    assert!(second.iter().sum::<u32>() > first, "{first} {second:?}");
    assert_eq!(spread.accepted.len(), 2);
    // The count runs out a tick before the reserve; the reserve tick runs the rest.
    let (reserve, total) = (budget as usize - 1, second.iter().sum::<u32>());
    assert_eq!(spread.accepted[1].0, period + reserve as u64, "{second:?}");
    assert_eq!(second[reserve], total - first, "{second:?}");
    assert_eq!(spread.late, 0);
}

#[test]
fn the_host_unit_sizes_decode_the_chunks_of_the_m7_ones() {
    // 16,384 bins a slot: 4,096-logit decode units split the top-k pass too.
    let spec = spec_of([32, 32, 16]);
    let host = UnitSize {
        decode_bins: 4096,
        ..UnitSize::default()
    };
    let chunks = |unit| {
        let cfg = config(spread(60, 1), 32, unit);
        let r = run_on(
            spec_of([32, 32, 16]),
            cfg,
            &mut frames(&spec, 3),
            100,
            300,
            None,
        );
        let units: u32 = r.units.iter().sum();
        (
            r.accepted.into_iter().map(|(_, c)| c).collect::<Vec<_>>(),
            units,
        )
    };
    let ((m7, m7_units), (on_host, host_units)) = (chunks(UnitSize::default()), chunks(host));
    assert!(m7.len() == 3 && m7.iter().all(Option::is_some), "{m7:?}");
    assert_eq!(m7, on_host);
    assert!(host_units < m7_units, "{host_units} {m7_units}");
}

#[test]
fn a_small_frame_runs_the_fewest_units_a_tick_and_finishes_early() {
    // 36 units a frame: over the 39 ticks one a tick (done in the 36th), with `min_units` 6
    // in 6 ticks.
    let (period, budget, cap) = (50u64, 40u32, 8u8);
    for (min_units, done_after) in [(1u8, 36 - 1), (6, 36 / 6 - 1)] {
        let cfg = config(spread(budget, min_units), cap, UnitSize::default());
        let r = run(cfg, &mut frames(&spec(), 3), period, 3 * period);
        assert_eq!(r.accepted.len(), 3);
        for (i, (at, _)) in r.accepted.iter().enumerate().skip(1) {
            assert_eq!(*at, i as u64 * period + done_after, "min_units {min_units}");
        }
        let later = &r.units[period as usize..];
        assert!(later
            .iter()
            .all(|&u| u == 0 || u >= u32::from(min_units).min(36)));
    }
}

#[test]
fn a_spread_over_no_ticks_or_without_units_is_a_config_error() {
    let field = |f| Error::Config {
        field: f,
        value: 0.0,
    };
    for (pace, cap, want) in [
        (spread(0, 1), 4, field("pace.ticks")),
        (spread(10, 0), 4, field("pace.min_units")),
        (
            spread(10, 5),
            4,
            Error::Config {
                field: "pace.min_units",
                value: 5.0,
            },
        ),
        (weighted(10, 1, 0), 4, field("pace.decode_weight")),
        (
            weighted(10, 1, 5),
            4,
            Error::Config {
                field: "pace.decode_weight",
                value: 5.0,
            },
        ),
    ] {
        let cfg = config(pace, cap, UnitSize::default());
        assert_eq!(cfg.validate(), Err(want));
        let built: Result<Controller<'_, '_>, Error> =
            Controller::new(cfg, spec(), None, &mut [], [0.0; 6]);
        assert_eq!(built.err(), Some(want));
    }
    for pace in [spread(1, 1), spread(10, 4)] {
        assert!(config(pace, 4, UnitSize::default()).validate().is_ok());
    }
}

fn spread(ticks: u32, min_units: u8) -> Pace {
    weighted(ticks, min_units, 1)
}

fn weighted(ticks: u32, min_units: u8, decode_weight: u8) -> Pace {
    Pace::Spread {
        ticks,
        min_units,
        decode_weight,
    }
}
