//! The host simulator of the ActionMap controller: a 1 kHz loop with absolute deadlines (or a
//! mock clock), a policy producing chunks at 10-15 Hz, a first-order Cartesian plant with a
//! gripper, and a report (JSON, PNG) of latency, deadline misses, allocations, tracking error
//! and safety events. See `firmware-sim --help`.

pub mod alloc_count;
pub mod plant;
pub mod plot;
pub mod realtime;
pub mod report;
pub mod sim;
pub mod sim_policy;
