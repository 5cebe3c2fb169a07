//! The watchdog: no fresh chunk within the deadline means hold position.
//!
//! libfranka stops the robot after 20 consecutive missed commands; here the policy side is the
//! one that can fall silent (a stalled inference, a dead link), and the controller holds
//! position on the setpoint instead of running the last chunk's tail for ever.
//!
//! ```
//! use actionmap_controller::Watchdog;
//! let mut w = Watchdog::new(100);
//! assert!(w.expired(0));      // never fed
//! w.feed(10);
//! assert!(!w.expired(110) && w.expired(111));
//! ```

/// Deadline since the last fresh chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    deadline: u64,
    last: Option<u64>,
}

impl Watchdog {
    /// A watchdog with a deadline of `ticks`.
    pub fn new(ticks: u32) -> Watchdog {
        Watchdog {
            deadline: u64::from(ticks),
            last: None,
        }
    }

    /// A fresh chunk was accepted at `now`.
    pub fn feed(&mut self, now: u64) {
        self.last = Some(now);
    }

    /// Whether more than the deadline passed since the last feed (or it was never fed).
    pub fn expired(&self, now: u64) -> bool {
        self.last
            .is_none_or(|last| now.saturating_sub(last) > self.deadline)
    }
}
