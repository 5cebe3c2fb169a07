//! Gripper command debouncing: a changed request is commanded only once it persisted.
//!
//! The head's gripper readout can flicker around its threshold between consecutive chunks; a
//! real gripper takes hundreds of milliseconds per stroke, so toggling it on every flicker wears
//! it and drops objects. A request different from the commanded state must be seen on
//! `ticks` consecutive ticks; one that flips back earlier is reported as a bounce.
//!
//! ```
//! use actionmap_controller::Debounce;
//! let mut g = Debounce::new(3, false);
//! assert_eq!(g.update(Some(true)), (false, None));
//! assert_eq!(g.update(Some(false)), (false, Some(1))); // a 1-tick bounce
//! for _ in 0..2 { g.update(Some(true)); }
//! assert_eq!(g.update(Some(true)), (true, None));       // held for 3 ticks: closed
//! ```

/// The debouncer of one binary command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Debounce {
    state: bool,
    pending: u32,
    ticks: u32,
}

impl Debounce {
    /// A debouncer needing `ticks` (at least 1) consecutive requests, starting at `state`.
    pub fn new(ticks: u32, state: bool) -> Debounce {
        Debounce {
            state,
            pending: 0,
            ticks: ticks.max(1),
        }
    }

    /// The commanded state.
    pub fn state(&self) -> bool {
        self.state
    }

    /// One tick's request (`None`: no request, the state stays); returns the commanded state
    /// and, when a pending change was abandoned, for how many ticks it had been requested.
    pub fn update(&mut self, request: Option<bool>) -> (bool, Option<u32>) {
        match request {
            Some(r) if r != self.state => {
                self.pending += 1;
                if self.pending >= self.ticks {
                    self.state = r;
                    self.pending = 0;
                }
                (self.state, None)
            }
            _ => {
                let bounced = (self.pending > 0).then_some(self.pending);
                self.pending = 0;
                (self.state, bounced)
            }
        }
    }
}
