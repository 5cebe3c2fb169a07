//! The trainer's threads: how its matrix products are split, and rayon's global pool that runs
//! them, the training thread one of its threads.
//!
//! An f32 fit's weights depend on how its products are split ([`par`], `--threads`), never on
//! how many threads run the pieces (a bf16 fit's depend on neither): one thread running
//! two-way products trains the weights of two threads, bit for bit (`cli/tests/threads.rs`).
//! So the pool takes only the cores that are free when it is built ([`free_cores`]): with
//! another process keeping one of two cores busy, two threads trained the published head at
//! 1.52 s a step, one at 1.03 s, because every parallel loop waits for the thread that shares
//! its core with the other process.
//!
//! Rayon's default pool leaves the calling thread outside: every parallel loop is handed to a
//! worker while the caller sleeps, and the workers spin for a while after each loop. Here the
//! caller runs its share of every loop, and a one-thread pool is the caller alone.
//!
//! ```
//! let t = actionmap_trainer::threads::init(Some(1))?;
//! assert_eq!((t.splits, t.workers), (1, 1));
//! assert_eq!(rayon::current_num_threads(), 1);
//! # Ok::<(), rayon::ThreadPoolBuildError>(())
//! ```

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use actionmap_infer::engine::{rayon_par, split};
use faer::Par;

/// The products' split set by [`init`]; 0 before it (the pool's size is used then).
static SPLITS: AtomicUsize = AtomicUsize::new(0);

/// What [`init`] set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Threads {
    /// Ways every product is split: what the results depend on.
    pub splits: usize,
    /// Threads in the pool: `splits`, or fewer when fewer cores were free.
    pub workers: usize,
    /// Cores this process may run on.
    pub cores: usize,
    /// Of those, the ones other processes kept busy while the pool was built.
    pub busy: usize,
}

/// Splits products `threads` ways (default: `RAYON_NUM_THREADS`, else every core) and builds
/// rayon's global pool with that many threads, fewer when other processes keep cores busy (at
/// least one), the calling thread one of them; an error if the pool was already built.
pub fn init(threads: Option<usize>) -> Result<Threads, rayon::ThreadPoolBuildError> {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let from_env = || {
        std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok())
    };
    let splits = threads.or_else(from_env).unwrap_or(cores).max(1);
    let free = free_cores(cores, Duration::from_millis(100));
    let workers = splits.min(free).max(1);
    rayon::ThreadPoolBuilder::new()
        .use_current_thread()
        .num_threads(workers)
        .build_global()?;
    SPLITS.store(splits, Ordering::Relaxed);
    Ok(Threads {
        splits,
        workers,
        cores,
        busy: cores - free,
    })
}

/// faer's parallelism for the trainer's products: the split [`init`] set, else the pool's size.
pub fn par() -> Par {
    match SPLITS.load(Ordering::Relaxed) {
        0 => rayon_par(),
        n => split(n),
    }
}

/// Of `cores`, those no other process kept busy over `window` (Linux: `/proc/stat`'s busy time
/// over the window, a core counted busy from half its time); all of them where that cannot be
/// read. Never more than `cores`.
pub fn free_cores(cores: usize, window: Duration) -> usize {
    let Some(before) = cpu_times() else {
        return cores;
    };
    std::thread::sleep(window);
    let Some(after) = cpu_times() else {
        return cores;
    };
    let (busy, total) = (after.0 - before.0, after.1 - before.1);
    if total == 0 {
        return cores;
    }
    // Busy time over the window, in cores of the whole machine (`after.2` of them).
    let busy_cores = (busy as f64 / total as f64 * after.2 as f64).round() as usize;
    cores.saturating_sub(busy_cores)
}

/// `/proc/stat`'s busy (user, nice, system, irq, softirq) and total jiffies over all CPUs, and
/// how many CPUs that is.
fn cpu_times() -> Option<(u64, u64, usize)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpus = stat
        .lines()
        .filter(|l| l.starts_with("cpu") && !l.starts_with("cpu "))
        .count();
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let busy = [0, 1, 2, 5, 6].iter().filter_map(|&i| v.get(i)).sum();
    let total = v.iter().take(8).sum();
    Some((busy, total, cpus))
}
