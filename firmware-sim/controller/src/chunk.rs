//! Decoded action chunks, the controller's unit of input.
//!
//! A [`Chunk`] is what the policy commands for the next few control steps: per step an
//! end-effector delta in robot units (`x y z`, then `roll pitch yaw`, zero without rotation), a
//! gripper request and the decoder's confidence. It carries the tick of the observation it was
//! computed from, so the controller can tell how much of it is already in the past.
//!
//! ```
//! use actionmap_controller::{Chunk, Field, Reject, Step};
//! let mut c = Chunk::new(7, 100);
//! c.push(Step::translation([0.01, 0.0, -0.01], Some(true), 0.8))?;
//! assert_eq!(c.check(&[0.05; 6]), Ok(()));
//! c.push(Step::translation([f32::NAN, 0.0, 0.0], None, 0.8))?;
//! assert_eq!(c.check(&[0.05; 6]), Err(Reject::NonFinite { step: 1, field: Field::Axis(0) }));
//! # Ok::<(), actionmap_controller::Reject>(())
//! ```

use actionmap_core::{Action, ActionLayout};

use crate::event::{Field, Reject};

/// Controlled axes: `x y z roll pitch yaw`.
pub const AXES: usize = 6;
/// Longest chunk the controller holds (a head's chunk must not be longer).
pub const MAX_STEPS: usize = 32;

/// One step of a chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// End-effector delta over one control step, robot units: `x y z roll pitch yaw`.
    pub delta: [f32; AXES],
    /// Requested gripper state (`Some(true)` is closed); `None` for a head without a gripper.
    pub gripper: Option<bool>,
    /// The decoder's peak mass (the smallest over the step's heatmap branches), in `[0, 1]`.
    pub confidence: f32,
}

impl Step {
    /// A translation-only step (no rotation).
    pub fn translation(delta: [f32; 3], gripper: Option<bool>, confidence: f32) -> Step {
        let [x, y, z] = delta;
        Step {
            delta: [x, y, z, 0.0, 0.0, 0.0],
            gripper,
            confidence,
        }
    }

    /// A step from an action decoded by the core: translation and rotation dimensions of
    /// `layout` become the delta, the gripper readout the request.
    pub fn from_action(layout: &ActionLayout, action: &Action, confidence: f32) -> Step {
        let v = action.as_slice();
        let mut delta = [0.0; AXES];
        let rot = layout.rot();
        let dims = layout.trans().into_iter().chain(rot.into_iter().flatten());
        for (d, dim) in delta.iter_mut().zip(dims) {
            *d = v.get(dim).copied().unwrap_or(0.0);
        }
        Step {
            delta,
            gripper: action.gripper.map(|g| g.closed),
            confidence,
        }
    }
}

/// A decoded chunk: up to [`MAX_STEPS`] steps, a sequence number and its observation tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Chunk {
    /// Sequence number; the controller accepts only increasing ones.
    pub seq: u32,
    /// Control tick at which the observation behind this chunk was taken.
    pub obs_tick: u64,
    /// The steps, in execution order.
    pub steps: heapless::Vec<Step, MAX_STEPS>,
}

impl Chunk {
    /// An empty chunk.
    pub fn new(seq: u32, obs_tick: u64) -> Chunk {
        Chunk {
            seq,
            obs_tick,
            steps: heapless::Vec::new(),
        }
    }

    /// Appends a step; a full chunk is [`Reject::TooLong`].
    pub fn push(&mut self, step: Step) -> Result<(), Reject> {
        self.steps.push(step).map_err(|_| Reject::TooLong {
            len: MAX_STEPS + 1,
            max: MAX_STEPS,
        })
    }

    /// Checks the content: at least one step, every value finite, every delta within
    /// `max_step` per axis, confidences in `[0, 1]`.
    pub fn check(&self, max_step: &[f32; AXES]) -> Result<(), Reject> {
        if self.steps.is_empty() {
            return Err(Reject::Empty);
        }
        for (i, s) in self.steps.iter().enumerate() {
            let step = i as u16;
            for (a, (&d, &limit)) in s.delta.iter().zip(max_step).enumerate() {
                let field = Field::Axis(a as u8);
                if !d.is_finite() {
                    return Err(Reject::NonFinite { step, field });
                }
                if d.abs() > limit {
                    return Err(Reject::TooLarge {
                        step,
                        field,
                        value: d,
                        limit,
                    });
                }
            }
            if !s.confidence.is_finite() {
                return Err(Reject::NonFinite {
                    step,
                    field: Field::Confidence,
                });
            }
            if !(0.0..=1.0).contains(&s.confidence) {
                return Err(Reject::TooLarge {
                    step,
                    field: Field::Confidence,
                    value: s.confidence,
                    limit: 1.0,
                });
            }
        }
        Ok(())
    }
}
