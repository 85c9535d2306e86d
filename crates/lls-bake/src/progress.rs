//! Progress reporting for the long phases of a bake.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Receives the bake's progress. Implementations must be cheap to `tick`
/// from many threads.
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

/// A progress bar per phase on stderr when it is a terminal; otherwise (a
/// log, CI) a line at every tenth of a long phase. One line per finished
/// phase, with its time, either way.
pub struct Bars {
    current: Mutex<Option<(ProgressBar, String, Instant)>>,
    tty: bool,
    total: AtomicU64,
    done: AtomicU64,
}

impl Bars {
    /// New reporter writing to stderr.
    pub fn new() -> Self {
        Bars {
            current: Mutex::new(None),
            tty: std::io::stderr().is_terminal(),
            total: AtomicU64::new(0),
            done: AtomicU64::new(0),
        }
    }
}

impl Default for Bars {
    fn default() -> Self {
        Self::new()
    }
}

impl Progress for Bars {
    fn phase(&self, name: &str, total: u64) {
        self.total.store(total, Ordering::Relaxed);
        self.done.store(0, Ordering::Relaxed);
        let target = if self.tty {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(total), target);
        // The template is a constant, so this cannot fail; fall back to the
        // default style rather than panic if it ever did.
        if let Ok(style) =
            ProgressStyle::with_template("{prefix:>12} [{bar:40}] {pos}/{len} {percent}% eta {eta}")
        {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(name.to_string());
        if let Ok(mut cur) = self.current.lock() {
            *cur = Some((bar, name.to_string(), Instant::now()));
        }
    }

    fn tick(&self, n: u64) {
        if !self.tty {
            let total = self.total.load(Ordering::Relaxed).max(1);
            let before = self.done.fetch_add(n, Ordering::Relaxed);
            let (a, b) = (before * 10 / total, (before + n) * 10 / total);
            if b > a
                && b < 10
                && let Ok(cur) = self.current.lock()
                && let Some((_, name, t)) = cur.as_ref()
            {
                eprintln!(
                    "{name:>12}: {}0% after {:.1} s",
                    b,
                    t.elapsed().as_secs_f64()
                );
            }
            return;
        }
        if let Ok(cur) = self.current.lock()
            && let Some((bar, _, _)) = cur.as_ref()
        {
            bar.inc(n);
        }
    }

    fn done(&self) {
        if let Ok(mut cur) = self.current.lock()
            && let Some((bar, name, t)) = cur.take()
        {
            bar.finish_and_clear();
            eprintln!("{name:>12}: done in {:.2} s", t.elapsed().as_secs_f64());
        }
    }
}
