//! SIGINT / SIGTERM during a fit: the loop finishes the step it is in, writes a checkpoint and
//! returns [`TrainError::Interrupted`](crate::TrainError::Interrupted); a second signal ends the
//! process at once (the checkpoint on disk is whole either way: it is written atomically).
//!
//! The handlers are the command line's to install ([`install`]); a library caller that does not
//! install them keeps its own signal dispositions, and can stop a fit with [`request`].

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The signal that asked to stop (0: none yet).
fn pending_signal() -> &'static Arc<AtomicUsize> {
    static PENDING: OnceLock<Arc<AtomicUsize>> = OnceLock::new();
    PENDING.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Routes SIGINT and SIGTERM to [`pending`]; a second one exits with status 128 + signal.
pub fn install() -> std::io::Result<()> {
    let seen = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Registered first, so it sees `seen` as the previous signal left it.
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(&seen))?;
        signal_hook::flag::register(sig, Arc::clone(&seen))?;
        signal_hook::flag::register_usize(sig, Arc::clone(pending_signal()), sig as usize)?;
    }
    Ok(())
}

/// Asks a running fit to stop as if `signal` had arrived.
pub fn request(signal: i32) {
    pending_signal().store(usize::try_from(signal).unwrap_or(0), Ordering::SeqCst);
}

/// Forgets a signal seen, so the next fit runs (a caller that resumes in the same process).
pub fn clear() {
    pending_signal().store(0, Ordering::SeqCst);
}

/// The signal that asked the fit to stop, if one has.
pub fn pending() -> Option<i32> {
    match pending_signal().load(Ordering::SeqCst) {
        0 => None,
        s => i32::try_from(s).ok(),
    }
}

/// The exit status for a run stopped by `signal`: 128 + its number, as a shell reports it.
pub fn exit_status(signal: i32) -> u8 {
    u8::try_from(128 + signal).unwrap_or(1)
}

/// A signal's name.
pub fn name(signal: i32) -> &'static str {
    match signal {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}
