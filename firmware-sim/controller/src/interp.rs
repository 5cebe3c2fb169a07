//! The plan: a chunk's deltas turned into a reference trajectory at the control rate.
//!
//! Step `k` of a chunk observed at tick `t0` covers ticks `t0 + k T .. t0 + (k + 1) T`, with
//! `T` the ticks per step; during it the reference moves by `delta_k / T` per tick, so it is
//! the linear interpolation between the chunk's waypoints at the policy's control rate. A chunk
//! accepted late starts at the step its age has reached (the steps before are in the past), and
//! the reference continues from where the previous plan left it, so replacing a chunk does not
//! jump.
//!
//! ```
//! use actionmap_controller::{interp::Plan, Chunk, Step};
//! let mut c = Chunk::new(1, 0);
//! c.push(Step::translation([0.01, 0.0, 0.0], None, 1.0))?;
//! c.push(Step::translation([0.0, 0.02, 0.0], None, 1.0))?;
//! let mut plan = Plan::new(c, [0.0; 6], 10);
//! for now in 0..20 {
//!     assert!(plan.advance(now, 1.0));
//! }
//! assert!(!plan.advance(20, 1.0)); // exhausted
//! let r = plan.reference();
//! assert!((r[0] - 0.01).abs() < 1e-6 && (r[1] - 0.02).abs() < 1e-6);
//! # Ok::<(), actionmap_controller::Reject>(())
//! ```

use crate::chunk::{Chunk, Step, AXES};

/// A chunk being executed.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    chunk: Chunk,
    reference: [f32; AXES],
    step_ticks: u32,
    current: Option<u16>,
}

impl Plan {
    /// A plan for `chunk` whose reference starts at `anchor`.
    pub fn new(chunk: Chunk, anchor: [f32; AXES], step_ticks: u32) -> Plan {
        Plan {
            chunk,
            reference: anchor,
            step_ticks: step_ticks.max(1),
            current: None,
        }
    }

    /// The chunk.
    pub fn chunk(&self) -> &Chunk {
        &self.chunk
    }

    /// The reference pose.
    pub fn reference(&self) -> [f32; AXES] {
        self.reference
    }

    /// Replaces the reference (after clamping it into the box).
    pub fn set_reference(&mut self, r: [f32; AXES]) {
        self.reference = r;
    }

    /// The index of the step running at `now` (`None` past the end or before the start).
    pub fn step_index(&self, now: u64) -> Option<u16> {
        let age = now.checked_sub(self.chunk.obs_tick)?;
        let k = age / u64::from(self.step_ticks);
        (k < self.chunk.steps.len() as u64).then_some(k as u16)
    }

    /// The step running at `now` and whether `now` is its first tick in this plan (`None` once
    /// exhausted).
    pub fn current(&self, now: u64) -> Option<(u16, Step, bool)> {
        let k = self.step_index(now)?;
        let step = *self.chunk.steps.get(usize::from(k))?;
        Some((k, step, self.current != Some(k)))
    }

    /// Advances the reference by one tick of the step running at `now`, its motion scaled by
    /// `scale`; false (and no motion) once the plan is exhausted.
    pub fn advance(&mut self, now: u64, scale: f32) -> bool {
        let Some((k, step, _)) = self.current(now) else {
            return false;
        };
        self.current = Some(k);
        let per_tick = scale / self.step_ticks as f32;
        for (r, d) in self.reference.iter_mut().zip(step.delta) {
            *r += d * per_tick;
        }
        true
    }
}
