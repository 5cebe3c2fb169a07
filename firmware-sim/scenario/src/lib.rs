//! The firmware's scenario, shared by the Cortex-M7 image and its host check.
//!
//! It embeds a small trained head (`data/head.amap`, 16x16x8 translation grid, `xyz g`) and
//! [`OBSERVATIONS`] held-out observations of the trainer's synthetic reaching set
//! (`data/features.f32`), both written by `cargo run --release -p actionmap-cli --bin
//! make-mcu-data`. [`run`] drives the controller for [`TICKS`] ticks, twice: with the head's
//! decoder and with [`CHAIN`], the temporally coherent decoder carrying the executed mode across
//! chunks. Every 100 ticks the next observation arrives as a features frame (the forward pass
//! and decode run inside the ticks), one corrupted chunk is sent and must be refused, and
//! everything is printed as lines of text.
//! The same function runs on the host and on the microcontroller, so their outputs must match
//! line for line; floats are printed with their bit patterns, so "match" means bit-identical.
//!
//! ```
//! let mut out = String::new();
//! let mut work = [0.0f32; actionmap_firmware_scenario::WORK_CAP];
//! let summary = actionmap_firmware_scenario::run(&mut out, &mut work, &mut || 0)?;
//! assert_eq!(summary.accepted, 2 * actionmap_firmware_scenario::OBSERVATIONS as u64);
//! assert!(out.lines().any(|l| l.starts_with("action seq=1 step=0 ")));
//! assert!(out.contains("pass decoder=chain:16:0.3:0.2:1.0:carry"));
//! # Ok::<(), actionmap_firmware_scenario::Error>(())
//! ```
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

use core::fmt::{self, Write};

use actionmap_controller::{Chunk, Config, Controller, Frame, Msg, Payload, QueueLink, Step, AXES};
use actionmap_core::coherence::{Carry, ChainParams};
use actionmap_core::math::Exp;
use actionmap_core::{Aligned, Decoder, Head, ModeParams};
use heapless::spsc::Queue;

/// The embedded weights file.
pub static HEAD: &Aligned<[u8]> = &Aligned(*include_bytes!("../data/head.amap"));
static FEATURES: &Aligned<[u8]> = &Aligned(*include_bytes!("../data/features.f32"));

/// Stored observations.
pub const OBSERVATIONS: usize = 4;
/// Feature width of the embedded head.
pub const FEATURE_WIDTH: usize = 32;
/// Control ticks run.
pub const TICKS: u64 = 400;
/// Ticks between observations (10 Hz at 1 kHz).
pub const OBS_PERIOD: u64 = 100;
/// Capacity of the work buffer [`run`] needs (slot logits plus forward scratch, rounded up).
pub const WORK_CAP: usize = 4096;
/// Decode units per tick.
pub const UNITS_PER_TICK: u8 = 4;
/// Print the setpoint every this many ticks.
pub const PRINT_EVERY: u64 = 10;
/// The second pass's decoder: `chain:16:0.3:0.2:1.0:carry` (k within the controller's 16).
pub const CHAIN: Decoder = Decoder::Chain(ChainParams {
    modes: ModeParams {
        k: 16,
        radius: 0.3,
        temperature: 1.0,
        exp: Exp::Exact,
    },
    smooth: 0.2,
    carry: Carry::Mode,
});

/// What can stop the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Error {
    /// The embedded head does not parse or does not fit the controller.
    Controller(actionmap_controller::Error),
    /// The embedded head does not parse.
    Core(actionmap_core::Error),
    /// The embedded head's shape differs from what the scenario stores.
    Shape {
        /// What differs.
        what: &'static str,
        /// Expected.
        expected: usize,
        /// Found.
        actual: usize,
    },
    /// Writing the output failed.
    Write,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Controller(e) => write!(f, "controller: {e}"),
            Error::Core(e) => write!(f, "embedded head: {e}"),
            Error::Shape {
                what,
                expected,
                actual,
            } => write!(f, "embedded data: {what} is {actual}, expected {expected}"),
            Error::Write => f.write_str("writing the output failed"),
        }
    }
}

impl From<fmt::Error> for Error {
    fn from(_: fmt::Error) -> Self {
        Error::Write
    }
}

/// Counters of a run, plus the slowest tick as measured by the caller's clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Summary {
    /// Chunks accepted.
    pub accepted: u64,
    /// Chunks and frames refused.
    pub rejected: u64,
    /// Decode units run.
    pub decode_units: u64,
    /// Largest clock difference over one tick (cycles on the MCU).
    pub max_tick_cycles: u32,
    /// The tick it happened in.
    pub max_tick_at: u64,
    /// Largest clock difference over a tick that ran no decode unit: the tick's own work
    /// (messages, interpolation, gate, limits, gripper).
    pub max_plain_tick_cycles: u32,
}

/// The controller settings of the scenario with `decoder` (`None`: the head's).
pub fn config(decoder: Option<Decoder>) -> Config {
    Config {
        // Bounded units (under 50k instructions each on the M7): four per tick decode a frame
        // of the embedded head well within the 100-tick observation period.
        units_per_tick: UNITS_PER_TICK,
        decoder,
        ..Config::default()
    }
}

/// Observation `i`'s features from the embedded file.
pub fn features(i: usize, out: &mut [f32; FEATURE_WIDTH]) -> Result<(), Error> {
    let bytes = FEATURES
        .0
        .get(i * 4 * FEATURE_WIDTH..(i + 1) * 4 * FEATURE_WIDTH);
    let bytes = bytes.ok_or(Error::Shape {
        what: "features file length",
        expected: OBSERVATIONS * 4 * FEATURE_WIDTH,
        actual: FEATURES.0.len(),
    })?;
    for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = f32::from_le_bytes([
            b.first().copied().unwrap_or(0),
            b.get(1).copied().unwrap_or(0),
            b.get(2).copied().unwrap_or(0),
            b.get(3).copied().unwrap_or(0),
        ]);
    }
    Ok(())
}

/// `v` and its bit pattern, the form every float is printed in.
struct Bits(f32);

impl fmt::Display for Bits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.6}/{:08x}", self.0, self.0.to_bits())
    }
}

fn write_axes(out: &mut impl Write, v: &[f32; AXES]) -> fmt::Result {
    for (name, x) in ["x", "y", "z"].iter().zip(v) {
        write!(out, " {name}={}", Bits(*x))?;
    }
    Ok(())
}

fn write_chunk(out: &mut impl Write, c: &Chunk) -> fmt::Result {
    for (k, s) in c.steps.iter().enumerate() {
        write!(out, "action seq={} step={k}", c.seq)?;
        write_axes(out, &s.delta)?;
        let g = match s.gripper {
            Some(true) => "closed",
            Some(false) => "open",
            None => "none",
        };
        writeln!(out, " gripper={g} confidence={}", Bits(s.confidence))?;
    }
    Ok(())
}

/// Runs the scenario, writing its lines to `out`; `clock` is read before and after each tick
/// (return 0 where no cycle counter exists). The summary counts both passes and keeps the
/// slowest tick of either.
pub fn run(
    out: &mut impl Write,
    work: &mut [f32; WORK_CAP],
    clock: &mut impl FnMut() -> u32,
) -> Result<Summary, Error> {
    let mut summary = Summary::default();
    for decoder in [None, Some(CHAIN)] {
        let s = pass(out, work, clock, decoder)?;
        summary.accepted += s.accepted;
        summary.rejected += s.rejected;
        summary.decode_units += s.decode_units;
        summary.max_plain_tick_cycles = summary.max_plain_tick_cycles.max(s.max_plain_tick_cycles);
        if s.max_tick_cycles > summary.max_tick_cycles {
            (summary.max_tick_cycles, summary.max_tick_at) = (s.max_tick_cycles, s.max_tick_at);
        }
    }
    Ok(summary)
}

/// One pass of the scenario with `decoder` (`None`: the head's).
fn pass(
    out: &mut impl Write,
    work: &mut [f32; WORK_CAP],
    clock: &mut impl FnMut() -> u32,
    decoder: Option<Decoder>,
) -> Result<Summary, Error> {
    let head = Head::from_bytes(&HEAD.0).map_err(Error::Core)?;
    let spec = head.spec().clone();
    if spec.feature_len() != FEATURE_WIDTH {
        return Err(Error::Shape {
            what: "head feature width",
            expected: FEATURE_WIDTH,
            actual: spec.feature_len(),
        });
    }
    let need = actionmap_controller::work_len(&spec, true);
    let work = work.get_mut(..need).ok_or(Error::Shape {
        what: "work buffer",
        expected: need,
        actual: WORK_CAP,
    })?;
    writeln!(
        out,
        "pass decoder={} head trans={:?} chunk={} params={} head decoder={}",
        decoder.unwrap_or(spec.decoder),
        spec.trans_grid.shape(),
        spec.chunk(),
        head.params().len(),
        spec.decoder
    )?;
    let mut obs = [[0.0f32; FEATURE_WIDTH]; OBSERVATIONS];
    for (i, o) in obs.iter_mut().enumerate() {
        features(i, o)?;
    }
    let mut ctl: Controller<'_, '_> =
        Controller::with_head(config(decoder), head, work, [0.0; AXES])
            .map_err(Error::Controller)?;
    let mut inbox = Queue::<Msg<'_>, 4>::new();
    let mut returns = Queue::<&mut [f32], 8>::new();
    let (mut tx, rx) = inbox.split();
    let (back, _returned) = returns.split();
    let mut link = QueueLink::new(rx, back);
    let mut pending = obs.iter_mut();
    let mut summary = Summary::default();
    for now in 0..TICKS {
        let seq = (now / OBS_PERIOD) as u32 + 1;
        if now % OBS_PERIOD == 0 {
            if let Some(o) = pending.next() {
                let f = Frame {
                    seq,
                    obs_tick: now,
                    payload: Payload::Features,
                    data: o,
                };
                if tx.enqueue(Msg::Frame(f)).is_err() {
                    writeln!(out, "queue full at tick {now}")?;
                }
            }
        }
        if now == OBS_PERIOD * 3 + OBS_PERIOD / 2 {
            // A corrupted chunk between two frames: refused, the plan goes on.
            let mut bad = Chunk::new(seq * 100, now);
            let nan = Step::translation([0.0, f32::NAN, 0.0], Some(false), 0.9);
            if bad.push(nan).is_err() || tx.enqueue(Msg::Chunk(bad)).is_err() {
                writeln!(out, "could not send the corrupted chunk")?;
            }
        }
        let units = ctl.stats().decode_units;
        let t0 = clock();
        let o = ctl.tick(now, &mut link);
        let dt = clock().wrapping_sub(t0);
        if ctl.stats().decode_units == units {
            summary.max_plain_tick_cycles = summary.max_plain_tick_cycles.max(dt);
        }
        if dt > summary.max_tick_cycles {
            (summary.max_tick_cycles, summary.max_tick_at) = (dt, now);
        }
        for e in &o.events {
            writeln!(out, "event tick={now} {}: {e}", e.kind())?;
        }
        if o.accepted.is_some() {
            if let Some(c) = ctl.plan_chunk() {
                write_chunk(out, c)?;
            }
        }
        if now % PRINT_EVERY == PRINT_EVERY - 1 {
            write!(out, "tick {now}")?;
            write_axes(out, &o.setpoint)?;
            writeln!(out, " gripper={}", Bits(o.gripper))?;
        }
    }
    let s = ctl.stats();
    (summary.accepted, summary.rejected, summary.decode_units) =
        (s.accepted, s.rejected, s.decode_units);
    writeln!(
        out,
        "summary ticks={} accepted={} rejected={} decode_units={} holds={} velocity_clips={} acceleration_clips={}",
        s.ticks, s.accepted, s.rejected, s.decode_units, s.holds, s.velocity_clips, s.acceleration_clips
    )?;
    Ok(summary)
}
