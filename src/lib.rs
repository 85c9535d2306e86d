//! What the `bake` and `render` binaries share: the thread pool, the
//! one-line error exit, progress bars and the resident-memory figure. All
//! the real work is in the library crates (`lls-core`, `lls-cache`,
//! `lls-bake`, `lls-render`).
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod progress;

use anyhow::{Context, Result, bail};

/// Runs `run`; on error prints `NAME: error: <one line>` to stderr and exits
/// with status 1 (a panic would exit 101: bad input must never get there).
pub fn main_with(name: &str, run: impl FnOnce() -> Result<()>) {
    if let Err(e) = run() {
        eprintln!("{name}: error: {}", lls_core::report::one_line(e.as_ref()));
        std::process::exit(1);
    }
}

/// Sizes the global thread pool for `-j THREADS` (all cores when `None`).
pub fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(j) = threads {
        if j == 0 {
            bail!("-j: must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(j)
            .build_global()
            .context("cannot start the thread pool")?;
    }
    Ok(())
}

/// The process's resident set size in bytes (Linux `/proc/self/status`),
/// or 0 where it cannot be read.
pub fn resident_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}
