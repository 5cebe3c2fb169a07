//! The controller's settings, with defaults for a 1 kHz loop under a 10 Hz policy.
//!
//! Time is counted in control ticks. A chunk step lasts [`Config::step_ticks`] ticks (the
//! policy's control rate, 20 Hz by default, LIBERO's); with 8-step chunks every 100 ms, each
//! chunk is cut off after about two steps by the next one (receding horizon), and the rest
//! of it is what the controller runs on if the policy falls behind.
//!
//! ```
//! use actionmap_controller::Config;
//! let cfg = Config::default();
//! assert_eq!((cfg.tick_hz, cfg.step_ticks, cfg.watchdog_ticks), (1000.0, 50, 200));
//! assert!(cfg.validate().is_ok());
//! ```

use actionmap_core::Decoder;

use crate::chunk::AXES;
use crate::error::Error;
use crate::gate::Gate;
use crate::limits::Limits;

/// How much one unit of work of each kind does ([`crate::job`]); the defaults keep every unit
/// under 50k instructions on a Cortex-M7 at every grid the firmware image measures
/// (`bash firmware-sim/qemu.sh` prints the worst unit of each kind against that budget).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnitSize {
    /// Multiply-adds of a forward-pass unit (whole rows of a layer, at least one).
    pub forward_macs: u32,
    /// Logits a top-k decode unit reads (whole chunks of 256 or more, at least one).
    pub decode_bins: u32,
    /// Bins a confidence unit sums (whole blocks of 256, at least one).
    pub confidence_bins: u32,
}

impl Default for UnitSize {
    fn default() -> Self {
        UnitSize {
            forward_macs: 8192,
            decode_bins: 1024,
            confidence_bins: 512,
        }
    }
}

/// How the controller spreads a frame's decode units over ticks ([`Config::pace`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pace {
    /// [`Config::units_per_tick`] units every tick until the frame is decoded: the decode
    /// ends as early as the budget allows, and every tick of it costs the full budget.
    #[default]
    Fixed,
    /// A frame's units spread evenly over the `ticks` ticks from its arrival (the tick it is
    /// received in is the first), the last of them kept in reserve: each tick runs
    /// `ceil(remaining / (ticks left - 1))` units, at least `min_units` (a small frame is
    /// decoded early, not stretched over the budget) and at most [`Config::units_per_tick`].
    ///
    /// The remaining units are counted from the units the last decoded frame of the same
    /// payload took: every frame of a head, decoder and unit size takes the same number but
    /// for the top-k visits, which can take a few more units when [`UnitSize::decode_bins`] is
    /// below `k` chunks of the top-k pass. Without a count (the first frame), once the count is
    /// spent (the reserve tick's case when a frame takes more), or once the `ticks` have
    /// passed, a tick runs the full [`Config::units_per_tick`]. With `units_per_tick >=
    /// ceil(units / (ticks - 1))` a frame is decoded within its `ticks` (one taking more than
    /// the count, while the surplus fits the reserve tick; [`crate::Stats::late_decodes`]
    /// counts the others). `ticks` should leave room before the next frame arrives: a frame
    /// arriving first supersedes the one in progress.
    ///
    /// Units are counted by cost: a top-k decode unit as `decode_weight` units, every other
    /// kind as one, so that a tick of decode units costs about what a tick of confidence units
    /// does (the counts, the shares, `min_units` and the cap are all in these units).
    Spread {
        /// Ticks from a frame's arrival within which its decode should finish.
        ticks: u32,
        /// Fewest units a tick runs while the frame is pending (1 to `units_per_tick`).
        min_units: u8,
        /// What one top-k decode unit counts as (1 to `units_per_tick`; 1: every unit alike).
        decode_weight: u8,
    },
}

/// Everything the controller is told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Control rate in Hz.
    pub tick_hz: f32,
    /// Ticks per chunk step (the policy's control period).
    pub step_ticks: u32,
    /// Velocity, acceleration and workspace limits.
    pub limits: Limits,
    /// Largest accepted delta of one step per axis; a chunk beyond is rejected, not clipped.
    pub max_step: [f32; AXES],
    /// Hold position when no chunk was accepted for this many ticks.
    pub watchdog_ticks: u32,
    /// Confidence thresholds.
    pub gate: Gate,
    /// Ticks a changed gripper request must persist before it is commanded.
    pub debounce_ticks: u32,
    /// Most decode units (bounded steps of the forward pass, decode or confidence) spent per
    /// tick on a pending frame: every tick's with [`Pace::Fixed`], the cap with
    /// [`Pace::Spread`]; the default 4 is at most about 200k instructions, 0.4 ms of a 480 MHz
    /// Cortex-M7.
    pub units_per_tick: u8,
    /// How a frame's units are spread over ticks (default [`Pace::Fixed`]).
    pub pace: Pace,
    /// How much one unit of each kind does.
    pub unit: UnitSize,
    /// Decoder for frames; `None` uses the head's own.
    pub decoder: Option<Decoder>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            tick_hz: 1000.0,
            step_ticks: 50,
            limits: Limits::default(),
            max_step: [0.1, 0.1, 0.1, 0.5, 0.5, 0.5],
            watchdog_ticks: 200,
            gate: Gate::default(),
            debounce_ticks: 30,
            units_per_tick: 4,
            pace: Pace::Fixed,
            unit: UnitSize::default(),
            decoder: None,
        }
    }
}

fn positive(field: &'static str, value: f32) -> Result<(), Error> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::Config { field, value })
    }
}

impl Config {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), Error> {
        positive("tick_hz", self.tick_hz)?;
        for (field, v) in [
            ("step_ticks", self.step_ticks),
            ("watchdog_ticks", self.watchdog_ticks),
            ("debounce_ticks", self.debounce_ticks),
            ("units_per_tick", u32::from(self.units_per_tick)),
            ("unit.forward_macs", self.unit.forward_macs),
            ("unit.decode_bins", self.unit.decode_bins),
            ("unit.confidence_bins", self.unit.confidence_bins),
        ] {
            if v == 0 {
                return Err(Error::Config { field, value: 0.0 });
            }
        }
        if let Pace::Spread {
            ticks,
            min_units,
            decode_weight,
        } = self.pace
        {
            if ticks == 0 {
                return Err(Error::Config {
                    field: "pace.ticks",
                    value: 0.0,
                });
            }
            for (field, v) in [
                ("pace.min_units", min_units),
                ("pace.decode_weight", decode_weight),
            ] {
                if v == 0 || v > self.units_per_tick {
                    return Err(Error::Config {
                        field,
                        value: f32::from(v),
                    });
                }
            }
        }
        self.limits.validate()?;
        for &m in &self.max_step {
            if !(m.is_finite() && m >= 0.0) {
                return Err(Error::Config {
                    field: "max_step",
                    value: m,
                });
            }
        }
        self.gate.validate()?;
        if let Some(d) = &self.decoder {
            d.validate()?;
        }
        Ok(())
    }
}
