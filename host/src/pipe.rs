//! Output into a closed pipe ends the program quietly, as it ends `cat` or `grep`.
//!
//! Rust ignores `SIGPIPE`, so `trainer eval ... | head -1` would otherwise panic on the first
//! `println!` after `head` exits ("failed printing to stdout: Broken pipe"). The binaries call
//! [`default_sigpipe`] first thing (not `trainer serve`: a client that goes away must not end a
//! server); the tests spawn them into a closed pipe.
//!
//! ```
//! actionmap_host::pipe::default_sigpipe();
//! ```

/// Restores `SIGPIPE`'s default action (end the process) for the rest of the run.
pub fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: `signal` with `SIG_DFL` installs no handler of ours; nothing else in the
    // process has installed one for `SIGPIPE`.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
