//! Progress reporting for long work (a bake's phases, a frame's tiles): the
//! interface the libraries report to. The binaries implement it with
//! progress bars; libraries and tests use [`Silent`].

/// Receives progress. Implementations must be cheap to `tick` from many
/// threads.
pub trait Progress: Sync {
    /// A phase starts, with `total` units of work.
    fn phase(&self, name: &str, total: u64);
    /// `n` more units of the current phase are done.
    fn tick(&self, n: u64);
    /// The current phase is finished.
    fn done(&self);
}

/// Reports nothing (tests, library use).
pub struct Silent;

impl Progress for Silent {
    fn phase(&self, _: &str, _: u64) {}
    fn tick(&self, _: u64) {}
    fn done(&self) {}
}
