//! `firmware-sim`: runs the controller against the simulated robot and reports.
//!
//! ```sh
//! cargo run --release -p firmware-sim -- --seconds 10 --json target/firmware-sim/run.json
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use actionmap_controller::{Config, Pace, UnitSize};
use actionmap_core::{synth, Decoder, Head};
use actionmap_host::kernels::Dispatch;
use actionmap_host::synthetic::Synthetic;
use actionmap_host::{weights, Dataset};
use clap::Parser;
use firmware_sim::alloc_count::Counting;
use firmware_sim::report::Report;
use firmware_sim::sim::{self, Clock, Faults, Setup};
use firmware_sim::sim_policy::{synthetic_spec, Input, SimPolicy, Source};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs the ActionMap controller at 1 kHz against a simulated robot.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Simulated seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Write the JSON report here (the figures go next to it: STEM.trajectory.png,
    /// STEM.latency.png).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Deterministic mode: a mock clock, one thread, bit-identical trajectories.
    #[arg(long)]
    mock_clock: bool,
    /// Mock clock: ticks (ms) from observation to the chunk's arrival.
    #[arg(long, default_value_t = 30)]
    latency_ms: u64,
    /// Policy rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    policy_hz: f32,
    /// What the policy sends.
    #[arg(long, value_enum, default_value_t = Input::Logits)]
    input: Input,
    /// Translation grid of the synthetic logits (without --head).
    #[arg(long, default_value = "48x48x24", value_parser = parse_grid)]
    grid: [usize; 3],
    /// A trained head (weights file) to replay features through; without it, synthetic logits.
    #[arg(long)]
    head: Option<PathBuf>,
    /// The features file replayed by --head (default: the trainer's synthetic set).
    #[arg(long)]
    features: Option<PathBuf>,
    /// Most decode units per tick (each bounded by the controller's unit sizes): the cap of the
    /// spread (what the first frame and a decode behind its spread run), or every tick's with
    /// --spread-ticks 0.
    #[arg(long, default_value_t = 32)]
    units_per_tick: u8,
    /// Spread each frame's decode units evenly over this many ticks from its arrival (the
    /// controller's Pace::Spread; the last tick is a reserve); 0: --units-per-tick every tick
    /// until decoded (Pace::Fixed, the Cortex-M7 image's pace).
    #[arg(long, default_value_t = 80)]
    spread_ticks: u32,
    /// Fewest units a tick of the spread runs while a frame is pending: a frame smaller than
    /// this many units per tick is decoded early instead of over the whole spread.
    #[arg(long, default_value_t = 8)]
    spread_min_units: u8,
    /// What one top-k decode unit counts as in the spread's per-tick share (1: every unit
    /// alike). On the host a decode unit, reading logits the policy thread has just written,
    /// costs about 3x a confidence unit: `--example unit_cost` and the README's table.
    #[arg(long, default_value_t = 3)]
    decode_weight: u8,
    /// Logits a top-k decode unit reads (the Cortex-M7's unit: 1024). On the host 4096 makes a
    /// chunk-maxima unit cost about what a 512-bin confidence unit does.
    #[arg(long, default_value_t = 4096)]
    decode_bins: u32,
    /// Decoder of the chunks (default: the head's), e.g. chain:16:0.3:0.2:1.0:carry; its k
    /// must fit the controller's top-k capacity of 16.
    #[arg(long)]
    decoder: Option<Decoder>,
    /// Real time: busy-wait this many microseconds before each deadline.
    #[arg(long, default_value_t = 200)]
    spin_us: u64,
    /// Real time: a tick starts no decode unit after this many microseconds (one unit a tick
    /// runs whatever the clock says; the pace owes the rest to the next ticks); 0: the pace's
    /// units whatever they cost.
    #[arg(long, default_value_t = 12)]
    tick_budget_us: u64,
    /// Real time: the control thread's SCHED_FIFO priority (1-99), on a CPU of its own with the
    /// process's memory locked, as a robot's control loop runs; 0: the normal scheduler. What
    /// the system refuses is reported, and the loop runs anyway.
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(0..=99))]
    rt_priority: u8,
    /// Run the controller on the core's portable kernels (what the Cortex-M7 image runs)
    /// instead of this CPU's (AVX-512 or AVX2: the same results, bit for bit, faster).
    #[arg(long)]
    portable_kernels: bool,
    /// Inject faults: a 500 ms policy stall at 40 % of the run, a NaN in every 25th frame and
    /// flattened heatmaps (a lost policy) in every 15th.
    #[arg(long)]
    faults: bool,
    /// Seed of the synthetic logits' noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the firmware scenario's expected output (the host run of the Cortex-M7 image's
    /// script) to this file and exit.
    #[arg(long)]
    mcu_expected: Option<PathBuf>,
}

fn parse_grid(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> = s
        .split('x')
        .map(|p| {
            p.trim()
                .parse::<usize>()
                .map_err(|e| format!("grid {s:?}: {e}"))
        })
        .collect::<Result<_, _>>()?;
    <[usize; 3]>::try_from(v).map_err(|_| format!("grid {s:?}: expected NXxNYxNZ, e.g. 48x48x24"))
}

/// Everything that can stop the simulator.
#[derive(Debug, thiserror::Error)]
enum SimError {
    #[error("{0}")]
    Usage(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Weights(#[from] actionmap_host::WeightsError),
    #[error(transparent)]
    Data(#[from] actionmap_host::DataError),
    #[error("head: {0}")]
    Core(#[from] actionmap_core::Error),
    #[error("controller: {0}")]
    Controller(#[from] actionmap_controller::Error),
    #[error("firmware scenario: {0}")]
    Scenario(actionmap_firmware_scenario::Error),
    #[error("{path}: drawing failed: {msg}")]
    Plot { path: PathBuf, msg: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn default_features() -> Result<PathBuf, SimError> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../target/data/synthetic-reach.safetensors");
    if !path.exists() {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io(&path))?;
        }
        Synthetic::default().write(&path)?;
    }
    Ok(path)
}

fn run(a: &Args) -> Result<(), SimError> {
    if let Some(path) = &a.mcu_expected {
        let mut out = String::new();
        let mut work = [0.0f32; actionmap_firmware_scenario::WORK_CAP];
        actionmap_firmware_scenario::run(&mut out, &mut work, &mut || 0)
            .map_err(SimError::Scenario)?;
        std::fs::write(path, out).map_err(io(path))?;
        return Ok(());
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 3600.0) {
        return Err(SimError::Usage(format!(
            "--seconds {} must be in (0, 3600]",
            a.seconds
        )));
    }
    if !(a.policy_hz.is_finite() && a.policy_hz > 0.0 && a.policy_hz <= 1000.0) {
        return Err(SimError::Usage(format!(
            "--policy-hz {} must be in (0, 1000]",
            a.policy_hz
        )));
    }
    let config = Config {
        units_per_tick: a.units_per_tick,
        pace: match a.spread_ticks {
            0 => Pace::Fixed,
            ticks => Pace::Spread {
                ticks,
                min_units: a.spread_min_units,
                decode_weight: a.decode_weight,
            },
        },
        unit: UnitSize {
            decode_bins: a.decode_bins,
            ..UnitSize::default()
        },
        decoder: a.decoder,
        ..Config::default()
    };
    config.validate()?;
    let ticks = (a.seconds * f64::from(config.tick_hz)).round() as u64;
    let model;
    let head: Option<Head<'_>>;
    let source;
    let spec;
    if let Some(path) = &a.head {
        model = weights::read(path)?;
        let h = Head::new(model.spec.clone(), &model.params)?;
        let fpath = match &a.features {
            Some(p) => p.clone(),
            None => default_features()?,
        };
        let data = Dataset::open(&fpath)?;
        if data.feature_row_len() != h.spec().feature_len() {
            return Err(SimError::Usage(format!(
                "{}: {} features per sample, the head {} takes {}",
                fpath.display(),
                data.feature_row_len(),
                path.display(),
                h.spec().feature_len()
            )));
        }
        spec = h.spec().clone();
        let scratch = vec![0.0; spec.scratch_len()];
        source = Source::Replay {
            head: Box::new(h.clone()),
            data,
            next: 0,
            scratch,
        };
        head = Some(h);
    } else {
        if a.input == Input::Features {
            return Err(SimError::Usage(
                "--input features needs a trained head (--head FILE)".into(),
            ));
        }
        spec = synthetic_spec(a.grid, 8)?;
        source = Source::Synthetic {
            rng: synth::Rng::new(a.seed),
            goal_ticks: 3000,
        };
        head = None;
    }
    let faults = if a.faults {
        Faults {
            stall: Some((ticks * 2 / 5, ticks * 2 / 5 + 500)),
            corrupt_every: 25,
            flatten_every: 15,
        }
    } else {
        Faults::default()
    };
    let clock = if a.mock_clock {
        Clock::Mock {
            latency: a.latency_ms,
        }
    } else {
        Clock::RealTime {
            spin: Duration::from_micros(a.spin_us),
            fifo_priority: (a.rt_priority > 0).then_some(a.rt_priority),
            tick_budget: (a.tick_budget_us > 0).then(|| Duration::from_micros(a.tick_budget_us)),
        }
    };
    let setup = Setup {
        ticks,
        policy_hz: a.policy_hz,
        input: a.input,
        clock,
        faults,
        config,
        kernels: if a.portable_kernels {
            Dispatch::Portable
        } else {
            Dispatch::detect()
        },
    };
    let mut spec = spec;
    if let Some(d) = a.decoder {
        spec.decoder = d;
    }
    let policy = SimPolicy::new(source, spec.clone());
    let rec = sim::run(&setup, policy, head)?;
    let run_info = serde_json::json!({
        "seconds": a.seconds,
        "tick_hz": config.tick_hz,
        "policy_hz": a.policy_hz,
        "clock": if a.mock_clock { "mock" } else { "realtime" },
        "input": a.input,
        "head": a.head.as_ref().map(|p| p.display().to_string()),
        "trans_grid": spec.trans_grid.shape(),
        "chunk": spec.chunk(),
        "decoder": spec.decoder.to_string(),
        "units_per_tick": a.units_per_tick,
        "spread_ticks": a.spread_ticks,
        "spread_min_units": a.spread_min_units,
        "decode_weight": a.decode_weight,
        "tick_budget_us": match setup.clock {
            Clock::RealTime { tick_budget, .. } => tick_budget.map(|b| b.as_micros() as u64),
            Clock::Mock { .. } => None,
        },
        "unit": {
            "forward_macs": config.unit.forward_macs,
            "decode_bins": config.unit.decode_bins,
            "confidence_bins": config.unit.confidence_bins,
        },
        "faults": a.faults,
        "kernels": setup.kernels.name(),
    });
    let mut report = Report::new(&rec, run_info);
    let t = &report.tick_us;
    println!(
        "{} ticks ({} periods), {} deadline misses; tick compute p50 {:.2} us, p99 {:.2} us, max {:.1} us; {} allocations in the loop",
        report.ticks, report.periods, report.deadline_misses, t.p50, t.p99, t.max, report.allocations_in_loop
    );
    if let Some(s) = &report.scheduling {
        let policy = s
            .fifo_priority
            .map_or("the normal scheduler".into(), |p| format!("SCHED_FIFO {p}"));
        let cpu = s
            .control_cpu
            .map_or("not pinned".into(), |c| format!("on CPU {c}"));
        let memory = if s.memory_locked {
            "locked"
        } else {
            "not locked"
        };
        let refused = if s.refused.is_empty() {
            String::new()
        } else {
            format!("; refused: {}", s.refused.join("; "))
        };
        println!("control thread: {policy}, {cpu}; memory {memory}{refused}");
    }
    if let Some(j) = &report.wake_late_us {
        println!(
            "wake-up lateness p50 {:.1} us, p99 {:.1} us, max {:.0} us",
            j.p50, j.p99, j.max
        );
    }
    let u = &report.tick_units;
    let s = &rec.stats;
    println!(
        "decode units per tick p50 {}, p99 {}, max {} ({} ticks cut short by the tick budget); {} frames superseded, {} decoded late; chunks accepted at age mean {:.1}, max {} ticks",
        u.p50, u.p99, u.max, s.time_cuts, s.superseded, s.late_decodes, report.accepted_age.0, report.accepted_age.1
    );
    println!(
        "tracking error mean {:.4}, max {:.4}; {} safety events {:?}; trajectory hash {}",
        report.tracking_error.mean,
        report.tracking_error.max,
        report.safety_events.len(),
        report.safety_event_counts,
        report.trajectory_hash
    );
    if let Some(json) = &a.json {
        if let Some(dir) = json.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let stem = json.with_extension("");
        let figs = [
            stem.with_extension("trajectory.png"),
            stem.with_extension("latency.png"),
        ];
        let plot_err = |p: &PathBuf, e: Box<dyn std::error::Error>| SimError::Plot {
            path: p.clone(),
            msg: e.to_string(),
        };
        firmware_sim::plot::trajectory(&report, f64::from(config.tick_hz), &figs[0])
            .map_err(|e| plot_err(&figs[0], e))?;
        firmware_sim::plot::latency(&report, &figs[1]).map_err(|e| plot_err(&figs[1], e))?;
        report.figures = figs.iter().map(|p| p.display().to_string()).collect();
        let text =
            serde_json::to_string_pretty(&report).map_err(|e| SimError::Usage(e.to_string()))?;
        std::fs::write(json, text).map_err(io(json))?;
        println!("wrote {} and {}", json.display(), report.figures.join(", "));
    }
    Ok(())
}

fn main() -> ExitCode {
    actionmap_host::pipe::default_sigpipe();
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
