//! Velocity and acceleration rate limits and the workspace box, per axis.
//!
//! The [`Limiter`] owns the setpoint `s` and its per-tick displacement `d` (velocity times the
//! tick period). Each tick it moves `s` toward a reference (or brakes to a stop without one)
//! with a displacement that satisfies, on every axis,
//!
//! - `|d| <= v_max dt` (velocity),
//! - `|d - d_prev| <= a_max dt^2` (acceleration),
//! - braking at `a_max` from the new position never leaves the box `[lo, hi]`.
//!
//! The last condition is what keeps the first two satisfiable at the walls: a setpoint that
//! approaches a wall too fast could not stop in time, and a clamp at the wall would be an
//! unbounded deceleration. With `delta = a_max dt^2`, braking from a per-tick displacement `d`
//! covers at most `(d + delta/2)^2 / (2 delta)` (the discrete sum `d + (d - delta) + ...`,
//! bounded above), so `d <= sqrt(2 delta m) - delta/2` keeps a stop within a margin `m`; any
//! `d <= min(m, delta)` is safe too, since the next tick can already be zero. The same bound,
//! with the distance to the reference as the margin, makes the setpoint arrive at a resting
//! reference without overshoot.
//!
//! ```
//! use actionmap_controller::{Limiter, Limits};
//! let limits = Limits::default();
//! let mut lim = Limiter::new(&limits, 1000.0, [0.0; 6])?;
//! let far = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0]; // beyond the box: the setpoint stops at x = hi
//! for _ in 0..5000 {
//!     lim.step(Some(&far));
//! }
//! assert!((lim.position()[0] - limits.hi[0]).abs() < 1e-4 && lim.position()[0] <= limits.hi[0]);
//! assert!(lim.velocity()[0].abs() < 1e-3);
//! # Ok::<(), actionmap_controller::Error>(())
//! ```

use crate::chunk::AXES;
use crate::error::Error;

/// Per-axis limits in robot units and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest speed per axis (units/s).
    pub max_vel: [f32; AXES],
    /// Largest acceleration per axis (units/s^2).
    pub max_acc: [f32; AXES],
    /// Workspace box, lower corner.
    pub lo: [f32; AXES],
    /// Workspace box, upper corner.
    pub hi: [f32; AXES],
}

impl Default for Limits {
    /// A 1 x 1 x 0.6 box around the origin, 1 unit/s and 10 units/s^2 in translation; a full
    /// turn, 2 rad/s and 20 rad/s^2 in rotation.
    fn default() -> Self {
        const PI: f32 = core::f32::consts::PI;
        Limits {
            max_vel: [1.0, 1.0, 1.0, 2.0, 2.0, 2.0],
            max_acc: [10.0, 10.0, 10.0, 20.0, 20.0, 20.0],
            lo: [-0.5, -0.5, -0.3, -PI, -PI, -PI],
            hi: [0.5, 0.5, 0.3, PI, PI, PI],
        }
    }
}

impl Limits {
    /// Checks that every limit is finite and positive and every box axis non-empty.
    pub fn validate(&self) -> Result<(), Error> {
        for (field, values) in [("max_vel", &self.max_vel), ("max_acc", &self.max_acc)] {
            if let Some(&value) = values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                return Err(Error::Config { field, value });
            }
        }
        for (&lo, &hi) in self.lo.iter().zip(&self.hi) {
            if !lo.is_finite() {
                return Err(Error::Config {
                    field: "box lo",
                    value: lo,
                });
            }
            if !(hi.is_finite() && hi > lo) {
                return Err(Error::Config {
                    field: "box hi",
                    value: hi,
                });
            }
        }
        Ok(())
    }

    /// Whether `p` lies inside the box.
    pub fn contains(&self, p: &[f32; AXES]) -> bool {
        p.iter()
            .zip(self.lo.iter().zip(&self.hi))
            .all(|(&x, (&lo, &hi))| (lo..=hi).contains(&x))
    }
}

/// Which limits were active in one tick (on any axis).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Clip {
    /// The velocity limit cut the displacement.
    pub velocity: bool,
    /// The acceleration limit cut the change of displacement.
    pub acceleration: bool,
    /// The box (braking room or reference clamp) cut the displacement.
    pub bounds: bool,
    /// The limits could not all be met (rounding): the box was kept; the axis.
    pub conflict: Option<u8>,
}

/// Largest per-tick displacement from which braking at `delta` per tick stops within `margin`.
fn stop_bound(margin: f32, delta: f32) -> f32 {
    let m = margin.max(0.0);
    let quadratic = actionmap_core::math::sqrt(2.0 * delta * m) - 0.5 * delta;
    quadratic.max(m.min(delta))
}

/// The rate limiter and box of the setpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Limiter {
    s: [f32; AXES],
    d: [f32; AXES],
    dmax: [f32; AXES],
    delta: [f32; AXES],
    lo: [f32; AXES],
    hi: [f32; AXES],
    hz: f32,
}

impl Limiter {
    /// A limiter at rest at `start`, which must lie inside the box.
    pub fn new(limits: &Limits, tick_hz: f32, start: [f32; AXES]) -> Result<Limiter, Error> {
        limits.validate()?;
        if !(tick_hz.is_finite() && tick_hz > 0.0) {
            return Err(Error::Config {
                field: "tick_hz",
                value: tick_hz,
            });
        }
        for (a, (&x, (&lo, &hi))) in start
            .iter()
            .zip(limits.lo.iter().zip(&limits.hi))
            .enumerate()
        {
            if !(lo..=hi).contains(&x) {
                return Err(Error::StartOutside {
                    axis: a as u8,
                    value: x,
                    lo,
                    hi,
                });
            }
        }
        let dt = 1.0 / tick_hz;
        Ok(Limiter {
            s: start,
            d: [0.0; AXES],
            dmax: limits.max_vel.map(|v| v * dt),
            delta: limits.max_acc.map(|a| a * dt * dt),
            lo: limits.lo,
            hi: limits.hi,
            hz: tick_hz,
        })
    }

    /// The setpoint.
    pub fn position(&self) -> [f32; AXES] {
        self.s
    }

    /// The setpoint's velocity (units/s).
    pub fn velocity(&self) -> [f32; AXES] {
        self.d.map(|d| d * self.hz)
    }

    /// Whether the setpoint is at rest.
    pub fn at_rest(&self) -> bool {
        self.d.iter().all(|&d| d == 0.0)
    }

    /// `target` clamped into the box; also returns the first clamped axis.
    pub fn clamp(&self, target: &[f32; AXES]) -> ([f32; AXES], Option<u8>) {
        let mut out = *target;
        let mut first = None;
        for (a, (x, (&lo, &hi))) in out.iter_mut().zip(self.lo.iter().zip(&self.hi)).enumerate() {
            let c = x.clamp(lo, hi);
            if c != *x && first.is_none() {
                first = Some(a as u8);
            }
            *x = c;
        }
        (out, first)
    }

    /// One tick toward `target` (clamped into the box), or braking to rest for `None` (and on
    /// any non-finite axis of `target`).
    pub fn step(&mut self, target: Option<&[f32; AXES]>) -> Clip {
        let mut clip = Clip::default();
        for a in 0..AXES {
            let (Some(s), Some(d), Some(&dmax), Some(&delta), Some(&lo), Some(&hi)) = (
                self.s.get_mut(a),
                self.d.get_mut(a),
                self.dmax.get(a),
                self.delta.get(a),
                self.lo.get(a),
                self.hi.get(a),
            ) else {
                continue;
            };
            // A non-finite reference axis brakes (a plan's reference is finite; this is the
            // public API's guard).
            let want = match target.and_then(|t| t.get(a)) {
                Some(&r) if r.is_finite() => {
                    let rc = r.clamp(lo, hi);
                    clip.bounds |= rc != r;
                    let e = rc - *s;
                    let mag = stop_bound(e.abs(), delta).min(dmax).min(e.abs());
                    if e >= 0.0 {
                        mag
                    } else {
                        -mag
                    }
                }
                _ => 0.0,
            };
            let up_acc = *d + delta;
            let dn_acc = *d - delta;
            let up_box = stop_bound(hi - *s, delta);
            let dn_box = -stop_bound(*s - lo, delta);
            let up = up_acc.min(dmax).min(up_box);
            let dn = dn_acc.max(-dmax).max(dn_box);
            let mut next = if dn <= up {
                want.clamp(dn, up)
            } else {
                clip.conflict = clip.conflict.or(Some(a as u8));
                // Rounding only: keep the side that stays in the box.
                if up_box < dn {
                    up
                } else {
                    dn
                }
            };
            if next != want {
                clip.velocity |= next == dmax || next == -dmax;
                clip.acceleration |= next == up_acc || next == dn_acc;
                clip.bounds |= next == up_box || next == dn_box;
            }
            let moved = (*s + next).clamp(lo, hi);
            next = moved - *s;
            *s = moved;
            *d = next;
        }
        clip
    }
}
