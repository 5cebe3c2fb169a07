//! The trainer's threads: rayon's global pool, with the training thread as one of its threads.
//!
//! Rayon's default pool leaves the calling thread outside: every parallel loop (each GEMM,
//! each per-logit pass, AdamW) is handed to a worker while the caller sleeps, and the workers
//! spin for a while after each loop. With `threads = 1` that meant a second thread that used
//! ~30 % of a core beside the one doing the work, taken from whatever job shares the machine.
//! Here the caller runs its share of every loop, and a one-thread pool is the caller alone.
//!
//! ```
//! actionmap_trainer::threads::init(Some(1))?;
//! assert_eq!(rayon::current_num_threads(), 1);
//! # Ok::<(), rayon::ThreadPoolBuildError>(())
//! ```

/// Builds rayon's global pool of `threads` threads (default: `RAYON_NUM_THREADS`, else every
/// core), the calling thread one of them; an error if the pool was already built.
pub fn init(threads: Option<usize>) -> Result<(), rayon::ThreadPoolBuildError> {
    let pool = rayon::ThreadPoolBuilder::new().use_current_thread();
    match threads {
        Some(n) => pool.num_threads(n),
        None => pool,
    }
    .build_global()
}
