//! Real-time scheduling of the simulator's loop, the way a robot's control loop is run
//! (ros2_control's controller manager asks for `SCHED_FIFO` too):
//!
//! 1. the process's pages are locked in memory (`mlockall`) before the loop's threads start, so
//!    the buffers it preallocated are never faulted in during the loop (the threads' own stacks
//!    come after, and are touched once);
//! 2. the control thread runs at a `SCHED_FIFO` priority, on a CPU of its own (the last one);
//! 3. the policy thread runs on the other CPUs, under the normal scheduler.
//!
//! Each step is asked for on its own; a refusal (no privilege, one CPU) is reported in
//! [`Scheduling::refused`], not fatal: the loop runs either way and the report says how it was
//! scheduled.
//!
//! ```
//! use firmware_sim::realtime::Scheduling;
//! let s = Scheduling::default();
//! assert!(s.fifo_priority.is_none() && s.refused.is_empty());
//! ```

use serde::Serialize;

/// How the loop's threads were scheduled, as granted.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Scheduling {
    /// The control thread's `SCHED_FIFO` priority (`None`: the normal scheduler).
    pub fifo_priority: Option<u8>,
    /// The CPU the control thread was pinned to.
    pub control_cpu: Option<usize>,
    /// The CPUs the policy thread was pinned to (empty: not pinned).
    pub policy_cpus: Vec<usize>,
    /// Whether the process's memory was locked for the loop.
    pub memory_locked: bool,
    /// What was asked for and refused, with the system's reason.
    pub refused: Vec<String>,
}

/// The CPUs this process may run on (its affinity mask: `taskset` and cgroups count).
#[cfg(target_os = "linux")]
fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: an all-zero `cpu_set_t` is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a live `cpu_set_t` of the size passed; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok((0..libc::CPU_SETSIZE as usize)
        // SAFETY: `cpu` is below `CPU_SETSIZE`, within the set.
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect())
}

/// Pins the calling thread to `cpus`.
#[cfg(target_os = "linux")]
fn pin(cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: as in `allowed_cpus`.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        // SAFETY: `cpu` came from `allowed_cpus`, below `CPU_SETSIZE`.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: as in `allowed_cpus`.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Affinity masks are Linux's.
#[cfg(not(target_os = "linux"))]
fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// Affinity masks are Linux's.
#[cfg(not(target_os = "linux"))]
fn pin(_: &[usize]) -> std::io::Result<()> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// The CPU the control thread takes and those left to the policy: the last allowed one and the
/// rest, or why not. Read once per run; [`enter_control`] and [`enter_policy`] take its parts.
pub fn split_cpus() -> Result<(usize, Vec<usize>), String> {
    let mut cpus = allowed_cpus().map_err(|e| format!("sched_getaffinity: {e}"))?;
    match cpus.pop() {
        Some(control) if !cpus.is_empty() => Ok((control, cpus)),
        _ => Err("fewer than 2 CPUs allowed".into()),
    }
}

/// Locks the process's current pages in memory (faulting in those not yet touched) until
/// [`unlock_memory`]. Future allocations are not locked, so none can fail on the lock limit.
pub fn lock_memory(s: &mut Scheduling) {
    // SAFETY: `mlockall` takes flags only and touches no memory of ours.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT) };
    if rc == 0 {
        s.memory_locked = true;
    } else {
        let e = std::io::Error::last_os_error();
        s.refused.push(format!("mlockall(MCL_CURRENT): {e}"));
    }
}

/// Undoes [`lock_memory`].
pub fn unlock_memory(s: &Scheduling) {
    if s.memory_locked {
        // SAFETY: as in `lock_memory`.
        unsafe { libc::munlockall() };
    }
}

/// Makes the calling thread the control thread: pinned to `cpu` ([`split_cpus`]'s, or why
/// there is none), then `SCHED_FIFO` at `priority` (1 to 99).
pub fn enter_control(priority: u8, cpu: Result<usize, &str>, s: &mut Scheduling) {
    match cpu.map_err(str::to_string).and_then(|cpu| {
        pin(&[cpu]).map_err(|e| format!("sched_setaffinity to CPU {cpu}: {e}"))?;
        Ok(cpu)
    }) {
        Ok(cpu) => s.control_cpu = Some(cpu),
        Err(e) => s.refused.push(format!("pin the control thread: {e}")),
    }
    if !(1..=99).contains(&priority) {
        s.refused.push(format!(
            "SCHED_FIFO {priority}: priorities run from 1 to 99"
        ));
        return;
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a live `sched_param`; the thread is the caller's own.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        s.fifo_priority = Some(priority);
    } else {
        let e = std::io::Error::from_raw_os_error(rc);
        s.refused.push(format!("SCHED_FIFO {priority}: {e}"));
    }
}

/// Pins the calling thread (the policy's) to `cpus`, those the control thread leaves; returns
/// them, or nothing when it could not be pinned (the control thread then shares them all).
pub fn enter_policy(cpus: &[usize]) -> Vec<usize> {
    match pin(cpus) {
        Ok(()) => cpus.to_vec(),
        Err(_) => Vec::new(),
    }
}
