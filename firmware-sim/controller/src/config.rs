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
    /// Decode units (single core calls) spent per tick on a pending frame.
    pub units_per_tick: u8,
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
            units_per_tick: 1,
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
        ] {
            if v == 0 {
                return Err(Error::Config { field, value: 0.0 });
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
