//! The thread count of a process that trains.
//!
//! candle's CPU matrix products split work across `RAYON_NUM_THREADS` threads (all cores
//! when it is unset). At this project's sizes (64-128 units, batches of about 100) waking
//! and spinning those threads costs more than it saves: `cargo run --example qaoa6` trained
//! 2.5 times faster on one thread than on the default two of a 2-core machine, with
//! identical numbers (`docs/benchmarks.md`). Binaries therefore call
//! [`default_to_one_thread`] first thing in `main`; an explicit `RAYON_NUM_THREADS` wins.

/// Sets `RAYON_NUM_THREADS=1` unless the variable is already set. Returns the value in
/// force afterwards.
///
/// # Safety
/// Call it at the very start of `main`, before any other thread exists: it writes the
/// process environment (`std::env::set_var`), and doing so while another thread may read
/// or write it is undefined behaviour on some platforms.
pub unsafe fn default_to_one_thread() -> String {
    match std::env::var("RAYON_NUM_THREADS") {
        Ok(v) => v,
        Err(_) => {
            // SAFETY: this function's own precondition (no other thread yet).
            unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
            "1".to_owned()
        }
    }
}

/// The most threads a command's pool may have: far above any machine's cores that these
/// workloads scale to, low enough that a typo (`--threads 100000`) is an error, not a
/// machine brought to a crawl.
pub const MAX_THREADS: usize = 256;

/// Runs `work` on a rayon pool of its own with `threads` threads (`None`: every core), for
/// the commands whose numbers do not depend on the thread count.
///
/// # Errors
/// [`crate::ExperimentError::InvalidValue`] naming `--threads` for 0 or more than
/// [`MAX_THREADS`] threads or when the
/// pool cannot be built; `work`'s error.
pub(crate) fn on_pool<T: Send>(
    threads: Option<usize>,
    work: impl FnOnce() -> crate::Result<T> + Send,
) -> crate::Result<T> {
    if let Some(n) = threads
        && !(1..=MAX_THREADS).contains(&n)
    {
        return Err(crate::ExperimentError::invalid(
            "--threads",
            format!(
                "{n} threads: must be in 1..={MAX_THREADS} (the work is split into fixed \
                 chunks, so threads beyond the cores only add switching)"
            ),
        ));
    }
    let threads = threads
        .or_else(|| std::thread::available_parallelism().ok().map(usize::from))
        .unwrap_or(1);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| crate::ExperimentError::invalid("--threads", e.to_string()))?
        .install(work)
}
