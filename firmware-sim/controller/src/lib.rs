//! A 1 kHz end-effector controller for the ActionMap head, in the spirit of libfranka's
//! real-time interface: `#![no_std]`, no allocator, bounded work per tick.
//!
//! A lower-rate policy side (10-15 Hz) sends action chunks through a bounded lock-free queue
//! ([`queue`]): already decoded chunks, a head's logits, or features for the head's forward pass.
//! Every tick the [`Controller`]
//!
//! 1. takes what arrived (at most [`controller::MAX_RECV`] messages),
//! 2. spends a bounded number of decode units on a pending frame ([`job`]): a bounded step of
//!    a slot's forward pass, of a branch's top-k decode or of its confidence (sizes in
//!    [`Config::unit`]), or a chain's choice; [`Config::units_per_tick`] of them, or with
//!    [`Pace::Spread`] the frame's units spread evenly over the ticks until it is due (a
//!    top-k unit counted as several, by its cost), [`Config::units_per_tick`] at most; with
//!    [`Controller::tick_until`], none started (but the first) once a clock says the tick's
//!    time is spent,
//! 3. checks the newest chunk ([`chunk`]: finite, in range, fresh, in order) and makes it the
//!    plan, skipping the steps its age already covers ([`interp`]),
//! 4. advances the reference along the plan's per-step deltas at the policy's control rate,
//!    scaled or stopped by the confidence [`gate`], stopped by the [`watchdog`],
//! 5. rate-limits the setpoint in velocity and acceleration and keeps it (with room to brake)
//!    inside the workspace box ([`limits`]),
//! 6. debounces the gripper command ([`gripper`]),
//!
//! and returns the setpoint with every safety [`Event`] of the tick.
//!
//! ```
//! use actionmap_controller::{Chunk, Config, Controller, Msg, QueueLink, Step};
//! use actionmap_core::HeadSpec;
//! use heapless::spsc::Queue;
//!
//! let spec = HeadSpec::example()?;
//! let cfg = Config::default();
//! let mut work = [0.0f32; 0];
//! let mut ctl: Controller<'_, '_> = Controller::new(cfg, spec, None, &mut work, [0.0; 6])?;
//! let (mut inbox, mut returns) = (Queue::<Msg<'_>, 4>::new(), Queue::<&mut [f32], 4>::new());
//! let (mut tx, rx) = inbox.split();
//! let (back, _free) = returns.split();
//! let mut link = QueueLink::new(rx, back);
//!
//! let mut chunk = Chunk::new(1, 0);
//! for _ in 0..8 {
//!     chunk.push(Step::translation([0.002, 0.0, 0.0], Some(false), 0.9))?;
//! }
//! assert!(tx.enqueue(Msg::Chunk(chunk)).is_ok());
//! let mut x = 0.0;
//! for now in 0..100 {
//!     let out = ctl.tick(now, &mut link);
//!     assert!(out.events.is_empty());
//!     x = out.setpoint[0];
//! }
//! assert!(x > 0.0 && x < 0.008);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod chunk;
pub mod config;
pub mod controller;
pub mod error;
pub mod event;
pub mod gate;
pub mod gripper;
pub mod interp;
pub mod job;
pub mod limits;
pub mod queue;
pub mod watchdog;

pub use chunk::{Chunk, Step, AXES, MAX_STEPS};
pub use config::{Config, Pace, UnitSize};
pub use controller::{work_len, Controller, Mode, Output, Stats};
pub use error::Error;
pub use event::{Event, Field, HoldReason, Reject};
pub use gate::{Gate, Verdict};
pub use gripper::Debounce;
pub use limits::{Clip, Limiter, Limits};
pub use queue::{Frame, Link, Msg, Payload, QueueLink};
pub use watchdog::Watchdog;
