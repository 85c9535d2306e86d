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

/// Most threads `-j` may ask for, as a multiple of the CPUs the job may use.
pub const MAX_OVERSUBSCRIPTION: usize = 4;

/// The CPUs this process may use: `std::thread::available_parallelism`,
/// which follows the CPU affinity mask (`taskset`, a Slurm allocation) and
/// the cgroup CPU quota; 1 where it cannot be read.
pub fn available_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The thread count for `-j THREADS` given `cpus` usable CPUs: `cpus` when
/// `None`; an error for 0 or for more than [`MAX_OVERSUBSCRIPTION`] x `cpus`
/// (a typo or a stale script on a shared node, which would only thrash).
pub fn thread_count(threads: Option<usize>, cpus: usize) -> Result<usize> {
    let cpus = cpus.max(1);
    match threads {
        None => Ok(cpus),
        Some(0) => bail!("-j: must be at least 1"),
        Some(j) if j > MAX_OVERSUBSCRIPTION * cpus => bail!(
            "-j {j}: more than {MAX_OVERSUBSCRIPTION}x the {cpus} CPU{} this job may use \
             (available parallelism: affinity and cgroup quota); ask for at most {}",
            if cpus == 1 { "" } else { "s" },
            MAX_OVERSUBSCRIPTION * cpus
        ),
        Some(j) => Ok(j),
    }
}

/// Sizes the global thread pool for `-j THREADS`: by default the CPUs the
/// job may use ([`available_cpus`]), and at most [`MAX_OVERSUBSCRIPTION`]
/// times that. Returns the thread count.
pub fn set_threads(threads: Option<usize>) -> Result<usize> {
    let n = thread_count(threads, available_cpus())?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global()
        .context("cannot start the thread pool")?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_count_follows_the_cpus_and_refuses_absurd_requests() {
        assert_eq!(thread_count(None, 3).unwrap(), 3);
        assert_eq!(thread_count(None, 0).unwrap(), 1);
        assert_eq!(thread_count(Some(1), 2).unwrap(), 1);
        assert_eq!(thread_count(Some(8), 2).unwrap(), 8);
        let e = thread_count(Some(9), 2).unwrap_err().to_string();
        assert!(e.starts_with("-j 9: more than 4x the 2 CPUs"), "{e}");
        assert!(e.ends_with("ask for at most 8"), "{e}");
        let e = thread_count(Some(5), 1).unwrap_err().to_string();
        assert!(e.contains("the 1 CPU this job"), "{e}");
        assert!(thread_count(Some(0), 2).is_err());
    }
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
