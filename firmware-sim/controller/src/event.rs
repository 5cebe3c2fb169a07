//! What the controller reports: safety events and the reasons a chunk was refused.
//!
//! Every variant names what was wrong and where, and prints without allocating.
//!
//! ```
//! use actionmap_controller::{Event, Field, Reject};
//! let e = Event::Rejected { seq: 4, reason: Reject::NonFinite { step: 2, field: Field::Axis(1) } };
//! assert_eq!(e.to_string(), "chunk 4 rejected: step 2 y is not finite");
//! assert_eq!(e.kind(), "rejected");
//! ```

use core::fmt;

/// Which value of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// A delta axis, `0..6` for `x y z roll pitch yaw`.
    Axis(u8),
    /// The step's confidence.
    Confidence,
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const NAMES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];
        match *self {
            Field::Axis(a) => match NAMES.get(usize::from(a)) {
                Some(n) => f.write_str(n),
                None => write!(f, "axis {a}"),
            },
            Field::Confidence => f.write_str("confidence"),
        }
    }
}

/// Why a chunk or frame was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Reject {
    /// A chunk without steps.
    Empty,
    /// More steps than the controller holds.
    TooLong {
        /// Steps offered.
        len: usize,
        /// Most accepted.
        max: usize,
    },
    /// A NaN or infinity.
    NonFinite {
        /// Step index.
        step: u16,
        /// Which value.
        field: Field,
    },
    /// A value beyond its limit (a delta larger than one step may move, a confidence above 1).
    TooLarge {
        /// Step index.
        step: u16,
        /// Which value.
        field: Field,
        /// The value.
        value: f32,
        /// Its limit.
        limit: f32,
    },
    /// Every step of the chunk is already in the past.
    Stale {
        /// Ticks since the observation.
        age: u64,
        /// Ticks the chunk covers.
        horizon: u64,
    },
    /// An observation tick later than now.
    FromFuture {
        /// The chunk's observation tick.
        obs_tick: u64,
        /// The current tick.
        now: u64,
    },
    /// A sequence number not above the last accepted one.
    OutOfOrder {
        /// The chunk's number.
        seq: u32,
        /// The last accepted.
        last: u32,
    },
    /// A frame whose data length does not match the head.
    FrameLength {
        /// Elements expected.
        expected: usize,
        /// Elements given.
        actual: usize,
    },
    /// Features sent to a controller built without a head.
    NoHead,
    /// The core refused the frame's data (non-finite logits or features, ...).
    Decode(actionmap_core::Error),
}

impl fmt::Display for Reject {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Reject::Empty => f.write_str("no steps"),
            Reject::TooLong { len, max } => write!(f, "{len} steps, at most {max}"),
            Reject::NonFinite { step, field } => write!(f, "step {step} {field} is not finite"),
            Reject::TooLarge {
                step,
                field,
                value,
                limit,
            } => write!(f, "step {step} {field} = {value} exceeds {limit}"),
            Reject::Stale { age, horizon } => {
                write!(f, "stale: {age} ticks old, covers {horizon}")
            }
            Reject::FromFuture { obs_tick, now } => {
                write!(f, "observation tick {obs_tick} is after now ({now})")
            }
            Reject::OutOfOrder { seq, last } => {
                write!(f, "sequence {seq} is not after the last accepted {last}")
            }
            Reject::FrameLength { expected, actual } => {
                write!(f, "frame has {actual} values, the head needs {expected}")
            }
            Reject::NoHead => f.write_str("features sent but the controller has no head"),
            Reject::Decode(e) => write!(f, "decode failed: {e}"),
        }
    }
}

impl core::error::Error for Reject {}

/// Why the controller holds position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// No chunk accepted yet.
    Startup,
    /// No fresh chunk within the watchdog deadline.
    Watchdog,
    /// The plan's last step has been executed.
    Exhausted,
    /// The decoder's confidence fell below the hold threshold.
    LowConfidence,
}

impl fmt::Display for HoldReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            HoldReason::Startup => "startup",
            HoldReason::Watchdog => "watchdog",
            HoldReason::Exhausted => "chunk exhausted",
            HoldReason::LowConfidence => "low confidence",
        })
    }
}

/// A safety event of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Event {
    /// A chunk or frame was refused; the current plan (or hold) goes on.
    Rejected {
        /// Its sequence number.
        seq: u32,
        /// Why.
        reason: Reject,
    },
    /// A pending frame was dropped for a newer one before it was decoded.
    Superseded {
        /// The dropped frame's number.
        seq: u32,
    },
    /// The controller started holding position.
    Hold {
        /// Why.
        reason: HoldReason,
        /// The plan's sequence number (0 without one).
        seq: u32,
    },
    /// A step's confidence is below the slow-down threshold: the plan runs slower.
    SlowDown {
        /// The plan's sequence number.
        seq: u32,
        /// The step.
        step: u16,
        /// Its confidence.
        peak_mass: f32,
        /// The threshold.
        threshold: f32,
    },
    /// A step's confidence is below the hold threshold: the controller stops.
    LowConfidence {
        /// The plan's sequence number.
        seq: u32,
        /// The step.
        step: u16,
        /// Its confidence.
        peak_mass: f32,
        /// The threshold.
        threshold: f32,
    },
    /// The plan's reference left the workspace box and was clamped to it.
    WorkspaceClamp {
        /// The plan's sequence number.
        seq: u32,
        /// The first axis clamped.
        axis: u8,
    },
    /// A gripper toggle was requested for fewer ticks than the debounce time and ignored.
    GripperBounce {
        /// The state that was requested.
        requested_closed: bool,
        /// For how many ticks.
        ticks: u32,
    },
    /// The limits could not all be met (only through rounding): the box won.
    LimitConflict {
        /// The axis.
        axis: u8,
    },
}

impl Event {
    /// A short stable name per variant, for logs and JSON.
    pub fn kind(&self) -> &'static str {
        match self {
            Event::Rejected { .. } => "rejected",
            Event::Superseded { .. } => "superseded",
            Event::Hold { .. } => "hold",
            Event::SlowDown { .. } => "slow_down",
            Event::LowConfidence { .. } => "low_confidence",
            Event::WorkspaceClamp { .. } => "workspace_clamp",
            Event::GripperBounce { .. } => "gripper_bounce",
            Event::LimitConflict { .. } => "limit_conflict",
        }
    }
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Event::Rejected { seq, reason } => write!(f, "chunk {seq} rejected: {reason}"),
            Event::Superseded { seq } => write!(f, "frame {seq} superseded before decoding"),
            Event::Hold { reason, seq } => write!(f, "holding position ({reason}, chunk {seq})"),
            Event::SlowDown {
                seq,
                step,
                peak_mass,
                threshold,
            } => write!(
                f,
                "chunk {seq} step {step}: peak mass {peak_mass} below {threshold}, slowing down"
            ),
            Event::LowConfidence {
                seq,
                step,
                peak_mass,
                threshold,
            } => write!(
                f,
                "chunk {seq} step {step}: peak mass {peak_mass} below {threshold}, holding"
            ),
            Event::WorkspaceClamp { seq, axis } => write!(
                f,
                "chunk {seq}: reference clamped to the workspace box on {}",
                Field::Axis(axis)
            ),
            Event::GripperBounce {
                requested_closed,
                ticks,
            } => write!(
                f,
                "gripper {} request lasted {ticks} ticks, below the debounce time",
                if requested_closed { "close" } else { "open" }
            ),
            Event::LimitConflict { axis } => write!(
                f,
                "rate and box limits conflict on {} (rounding); the box was kept",
                Field::Axis(axis)
            ),
        }
    }
}
