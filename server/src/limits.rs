//! What one client may cost the server: connections held at once, time to finish the HTTP
//! handshake, time between messages.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Default `--max-connections`.
pub const DEFAULT_MAX_CONNECTIONS: usize = 64;

/// Default `--handshake-timeout`, in seconds: openpi's server (the `websockets` library)
/// allows a client as long to open.
pub const DEFAULT_HANDSHAKE_SECS: u64 = 10;

/// Default `--idle-timeout`, in seconds. openpi's client pings every 20 s, and any frame counts
/// as activity, so only a peer that sends nothing at all (or drips one message for this long)
/// is closed.
pub const DEFAULT_IDLE_SECS: u64 = 300;

/// The limits a server enforces per connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Connections served at once; the next is refused with a reason.
    pub max_connections: usize,
    /// From accepting a connection to its websocket upgrade (or its HTTP answer).
    pub handshake_timeout: Duration,
    /// Longest wait for a client's next frame, or for a reply to be taken by a client that does
    /// not read.
    pub idle_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_connections: DEFAULT_MAX_CONNECTIONS,
            handshake_timeout: Duration::from_secs(DEFAULT_HANDSHAKE_SECS),
            idle_timeout: Duration::from_secs(DEFAULT_IDLE_SECS),
        }
    }
}

/// Counts open connections against a cap.
#[derive(Debug)]
pub struct Slots {
    open: AtomicUsize,
    max: usize,
}

/// One open connection's place; freed when dropped.
#[derive(Debug)]
pub struct Slot(Arc<Slots>);

impl Slots {
    /// Room for `max` connections.
    pub fn new(max: usize) -> Arc<Slots> {
        Arc::new(Slots {
            open: AtomicUsize::new(0),
            max,
        })
    }

    /// A place, unless `max` are taken.
    pub fn acquire(self: &Arc<Self>) -> Option<Slot> {
        self.open
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < self.max).then_some(n + 1)
            })
            .ok()
            .map(|_| Slot(Arc::clone(self)))
    }

    /// Places taken now.
    pub fn open(&self) -> usize {
        self.open.load(Ordering::Acquire)
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.open.fetch_sub(1, Ordering::AcqRel);
    }
}
