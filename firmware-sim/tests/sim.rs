//! The simulator end to end: determinism on the mock clock, zero allocations in the loop,
//! the command line's JSON and figures, and its errors on bad input.

use std::process::Command;

use actionmap_controller::{Config, Pace, UnitSize};
use actionmap_core::synth;
use actionmap_host::kernels::Dispatch;
use firmware_sim::alloc_count::Counting;
use firmware_sim::sim::{self, Clock, Faults, Record, Setup};
use firmware_sim::sim_policy::{synthetic_spec, Input, SimPolicy, Source};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn run(clock: Clock, input: Input, seed: u64, faults: Faults) -> Record {
    run_on(clock, input, seed, faults, Dispatch::detect())
}

fn run_on(clock: Clock, input: Input, seed: u64, faults: Faults, kernels: Dispatch) -> Record {
    let spec = synthetic_spec([24, 24, 12], 8).unwrap();
    let source = Source::Synthetic {
        rng: synth::Rng::new(seed),
        goal_ticks: 1000,
    };
    let policy = SimPolicy::new(source, spec);
    let setup = Setup {
        ticks: 3000,
        policy_hz: 10.0,
        input,
        clock,
        faults,
        config: Config::default(),
        kernels,
    };
    sim::run(&setup, policy, None).unwrap()
}

fn bits(r: &Record) -> Vec<u32> {
    r.samples
        .iter()
        .flat_map(|s| s.setpoint.iter().chain(&s.plant).map(|v| v.to_bits()))
        .collect()
}

#[test]
fn mock_clock_is_bit_identical_and_depends_on_the_inputs() {
    let faults = Faults {
        stall: Some((1200, 1700)),
        corrupt_every: 7,
        flatten_every: 5,
    };
    let mock = Clock::Mock { latency: 30 };
    for input in [Input::Logits, Input::Decoded] {
        let (a, b) = (run(mock, input, 1, faults), run(mock, input, 1, faults));
        assert_eq!(a.hash, b.hash);
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.events, b.events);
        assert!(a.stats.accepted > 10, "{:?}", a.stats);
        let kinds: Vec<&str> = a.events.iter().map(|(_, e)| e.kind()).collect();
        for k in ["hold", "rejected", "low_confidence"] {
            assert!(kinds.contains(&k), "{input:?}: no {k} event in {kinds:?}");
        }
        assert_ne!(
            a.hash,
            run(mock, input, 2, faults).hash,
            "another seed, another trajectory"
        );
    }
}

#[test]
fn this_cpus_kernels_steer_as_the_portable_ones_do() {
    let faults = Faults {
        stall: None,
        corrupt_every: 9,
        flatten_every: 4,
    };
    let mock = Clock::Mock { latency: 30 };
    let a = run_on(mock, Input::Logits, 3, faults, Dispatch::Portable);
    for k in Dispatch::available() {
        let b = run_on(mock, Input::Logits, 3, faults, k);
        assert_eq!((a.hash, bits(&a)), (b.hash, bits(&b)), "{}", k.name());
        assert_eq!(a.events, b.events, "{}", k.name());
        assert_eq!(a.stats.decode_units, b.stats.decode_units, "{}", k.name());
    }
}

#[test]
fn the_coherent_decoder_runs_in_the_loop_without_allocating_in_bounded_units() {
    let spec = synthetic_spec([24, 24, 12], 8).unwrap();
    let chain = "chain:16:0.3:0.2:1.0:carry".parse().unwrap();
    let setup = |clock| Setup {
        ticks: 3000,
        policy_hz: 10.0,
        input: Input::Logits,
        clock,
        faults: Faults::default(),
        config: Config {
            decoder: Some(chain),
            ..Config::default()
        },
        kernels: Dispatch::detect(),
    };
    let source = || Source::Synthetic {
        rng: synth::Rng::new(4),
        goal_ticks: 1000,
    };
    let mock = Clock::Mock { latency: 30 };
    let a = sim::run(&setup(mock), SimPolicy::new(source(), spec.clone()), None).unwrap();
    let b = sim::run(&setup(mock), SimPolicy::new(source(), spec.clone()), None).unwrap();
    assert_eq!(a.allocations_in_loop, 0);
    assert_eq!(
        (a.hash, bits(&a)),
        (b.hash, bits(&b)),
        "bit-identical replay"
    );
    // 8 slots x (the top-k pass's steps, the modes, 14 confidence units of 512 bins) + the
    // chain's choice, at most `units_per_tick` units per tick.
    assert!(a.stats.accepted > 20, "{:?}", a.stats);
    let per_tick = u64::from(Config::default().units_per_tick);
    assert!(
        a.stats.decode_units <= per_tick * a.ticks,
        "at most {per_tick} units per tick: {:?}",
        a.stats
    );
    // The synthetic heatmaps are unimodal: the setpoint follows top-k's path closely.
    let topk = run(mock, Input::Logits, 4, Faults::default());
    let gap = a
        .samples
        .iter()
        .zip(&topk.samples)
        .map(|(x, y)| {
            let d: f32 = x
                .setpoint
                .iter()
                .zip(&y.setpoint)
                .map(|(p, q)| (p - q).powi(2))
                .sum();
            d.sqrt()
        })
        .fold(0.0, f32::max);
    let reach = topk
        .samples
        .iter()
        .map(|s| s.setpoint.iter().map(|v| v * v).sum::<f32>().sqrt())
        .fold(0.0, f32::max);
    eprintln!("largest gap to top-k's path {gap}, reach {reach}");
    assert!(
        gap < 0.1 * reach,
        "largest gap to top-k's path {gap}, reach {reach}"
    );
}

/// A mock-clock run of the 24x24x12 logits with `config`.
fn run_with(config: Config, ticks: u64) -> Record {
    let spec = synthetic_spec([24, 24, 12], 8).unwrap();
    let source = Source::Synthetic {
        rng: synth::Rng::new(5),
        goal_ticks: 1000,
    };
    let setup = Setup {
        ticks,
        policy_hz: 10.0,
        input: Input::Logits,
        clock: Clock::Mock { latency: 30 },
        faults: Faults::default(),
        config,
        kernels: Dispatch::detect(),
    };
    sim::run(&setup, SimPolicy::new(source, spec), None).unwrap()
}

#[test]
fn the_spread_pace_decodes_every_frame_within_its_ticks_in_even_shares() {
    let (budget, cap) = (80u32, 16u8);
    let host = |pace| Config {
        units_per_tick: cap,
        pace,
        unit: UnitSize {
            decode_bins: 4096,
            ..UnitSize::default()
        },
        ..Config::default()
    };
    // 31 observations; the last one's frame is not delivered before the end.
    let ticks = 3020;
    let fixed = run_with(host(Pace::Fixed), ticks);
    let spread = run_with(
        host(Pace::Spread {
            ticks: budget,
            min_units: 1,
            decode_weight: 1,
        }),
        ticks,
    );
    for r in [&fixed, &spread] {
        assert_eq!(r.allocations_in_loop, 0);
        assert_eq!(
            (r.stats.superseded, r.stats.rejected),
            (0, 0),
            "{:?}",
            r.stats
        );
        assert_eq!(r.accepted.len(), 30, "one chunk per 100 ms");
        assert!(r.tick_units.iter().all(|&u| u <= cap));
    }
    assert_eq!(spread.stats.late_decodes, 0);
    // Every frame takes the same units; the first (no count yet) runs at the cap, the others
    // in even shares over the budget but its reserve tick, arriving 30 ticks after their
    // observation: accepted at age 30 + budget - 2, not at 30 + units / cap.
    let units = spread.stats.decode_units / 30;
    assert_eq!(spread.stats.decode_units, units * 30);
    assert_eq!(fixed.stats.decode_units, spread.stats.decode_units);
    let share = units.div_ceil(u64::from(budget) - 1) as u8;
    assert!(share < cap / 2, "{units} units a frame");
    assert!(spread.tick_units[200..].iter().all(|&u| u <= share));
    let age = |r: &Record| r.accepted.iter().map(|a| a.2.unwrap()).collect::<Vec<_>>();
    assert!(age(&spread)[1..]
        .iter()
        .all(|&a| a == 30 + u64::from(budget) - 2));
    assert!(age(&fixed)
        .iter()
        .all(|&a| a == 30 + units.div_ceil(u64::from(cap)) - 1));
    // A spread whose share never falls below the cap is the fixed pace: the same ticks, the
    // same trajectory, bit for bit.
    let tight = run_with(
        host(Pace::Spread {
            ticks: 2,
            min_units: 1,
            decode_weight: 1,
        }),
        ticks,
    );
    assert_eq!((tight.hash, bits(&tight)), (fixed.hash, bits(&fixed)));
    assert_eq!(tight.accepted, fixed.accepted);
}

#[test]
fn the_loop_does_not_allocate() {
    let mock = run(
        Clock::Mock { latency: 30 },
        Input::Logits,
        1,
        Faults::default(),
    );
    assert_eq!(mock.allocations_in_loop, 0);
    let spin = std::time::Duration::from_micros(100);
    for fifo_priority in [None, Some(80)] {
        let rt = run(
            Clock::RealTime {
                spin,
                fifo_priority,
                tick_budget: None,
            },
            Input::Decoded,
            1,
            Faults::default(),
        );
        assert_eq!(rt.allocations_in_loop, 0, "{fifo_priority:?}");
        assert!(rt.ticks > 0 && rt.periods >= 3000 && rt.wake_late_ns.len() as u64 == rt.ticks);
        assert!(rt.stats.accepted > 0, "{:?}", rt.stats);
        // Each part of the real-time scheduling is granted or its refusal says why.
        match (fifo_priority, rt.scheduling) {
            (None, s) => assert_eq!(s, None),
            (Some(p), Some(s)) => {
                let refused = |what: &str| s.refused.iter().any(|r| r.starts_with(what));
                assert!(
                    s.fifo_priority == Some(p) || refused("SCHED_FIFO 80: "),
                    "{s:?}"
                );
                assert!(s.memory_locked || refused("mlockall"), "{s:?}");
                assert!(
                    s.control_cpu.is_some_and(|c| !s.policy_cpus.contains(&c))
                        || refused("pin the control thread: "),
                    "{s:?}"
                );
            }
            (Some(_), None) => panic!("a real-time loop without its scheduling"),
        }
    }
}

#[test]
fn a_tick_budget_bounds_the_units_a_real_time_tick_runs() {
    // A budget spent before the first unit: every tick runs one unit at most, and a 16x16x8
    // frame (about 70 units) is still decoded before the next one arrives.
    let spec = synthetic_spec([16, 16, 8], 8).unwrap();
    let timed = |tick_budget| {
        let source = Source::Synthetic {
            rng: synth::Rng::new(4),
            goal_ticks: 1000,
        };
        let setup = Setup {
            ticks: 1000,
            policy_hz: 10.0,
            input: Input::Logits,
            clock: Clock::RealTime {
                spin: std::time::Duration::from_micros(100),
                fifo_priority: None,
                tick_budget,
            },
            faults: Faults::default(),
            config: Config::default(),
            kernels: Dispatch::detect(),
        };
        sim::run(&setup, SimPolicy::new(source, spec.clone()), None).unwrap()
    };
    let cut = timed(Some(std::time::Duration::ZERO));
    assert!(cut.tick_units.iter().all(|&u| u <= 1));
    assert!(
        cut.stats.time_cuts > 0 && cut.stats.accepted > 0,
        "{:?}",
        cut.stats
    );
    assert_eq!(cut.allocations_in_loop, 0);
    let free = timed(None);
    assert_eq!(free.stats.time_cuts, 0);
    assert!(free.tick_units.iter().any(|&u| u > 1));
}

#[test]
fn a_priority_outside_fifos_range_is_refused_by_name() {
    let mut s = firmware_sim::realtime::Scheduling::default();
    firmware_sim::realtime::enter_control(100, Err("not pinned here"), &mut s);
    assert_eq!(s.fifo_priority, None);
    assert!(
        s.refused
            .iter()
            .any(|r| r == "SCHED_FIFO 100: priorities run from 1 to 99"),
        "{s:?}"
    );
}

#[test]
fn command_line_writes_the_report_and_figures() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli");
    let json = dir.join("run.json");
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(["--seconds", "2", "--grid", "16x16x8", "--faults", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    // Real time: every period of the 2 s is either a tick or skipped after a late wake-up (a
    // loaded machine skips many, so the tick count alone says little).
    let (ticks, periods) = (r["ticks"].as_u64().unwrap(), r["periods"].as_u64().unwrap());
    let skipped = r["skipped_periods"].as_u64().unwrap();
    assert!(
        ticks > 0 && periods >= 2000,
        "{ticks} ticks of {periods} periods"
    );
    assert_eq!(ticks + skipped, periods, "{r}");
    assert!(r["deadline_misses"].is_u64());
    for p in ["p50", "p99", "max"] {
        assert!(r["tick_us"][p].as_f64().unwrap() > 0.0, "tick_us.{p}");
    }
    assert_eq!(r["allocations_in_loop"].as_u64(), Some(0));
    // The default pace: spread, at most 32 units a tick, no decode unit started after 12 us.
    assert_eq!(r["run"]["spread_ticks"].as_u64(), Some(80));
    assert_eq!(r["run"]["tick_budget_us"].as_u64(), Some(12));
    assert!(r["controller"]["time_cuts"].is_u64());
    assert!(
        r["tick_units"]["max"].as_u64().unwrap() <= 32,
        "{}",
        r["tick_units"]
    );
    assert!(r["accepted"].is_array());
    assert!(!r["safety_events"].as_array().unwrap().is_empty());
    assert!(r["jitter_histogram"].is_array());
    // The default: SCHED_FIFO 80, granted or refused with the reason.
    let sched = &r["scheduling"];
    assert!(
        sched["fifo_priority"].as_u64() == Some(80)
            || sched["refused"].to_string().contains("SCHED_FIFO 80"),
        "{sched}"
    );
    for f in r["figures"].as_array().unwrap() {
        let bytes = std::fs::read(f.as_str().unwrap()).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}

#[test]
fn bad_input_is_a_typed_error_not_a_panic() {
    let cases: [(&[&str], &str); 8] = [
        (&["--grid", "4x4"], "expected NXxNYxNZ"),
        (&["--decode-bins", "0"], "unit.decode_bins = 0"),
        (&["--units-per-tick", "0"], "units_per_tick = 0"),
        (&["--spread-min-units", "33"], "pace.min_units = 33"),
        (&["--grid", "300x8x8"], "invalid grid axis"),
        (&["--input", "features"], "needs a trained head"),
        (&["--seconds", "0"], "--seconds 0 must be in"),
        (&["--rt-priority", "100"], "--rt-priority"),
    ];
    for (args, msg) in cases {
        let out = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(msg),
            "{args:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_closed_output_pipe_ends_the_run_quietly() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(["--seconds", "0.2", "--grid", "16x16x8", "--mock-clock"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed before the report is printed, as `| head -0` would.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(out.status.signal(), Some(libc::SIGPIPE), "{:?}", out.status);
    }
}
