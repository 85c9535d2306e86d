//! Progress bars for the binaries: the one implementation of
//! [`lls_core::progress::Progress`], for a bake's phases and a frame's tiles.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lls_core::progress::Progress;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A progress bar per phase on stderr when it is a terminal; otherwise (a
/// log, CI) a line at every tenth of a phase once it has run for a second.
/// With [`Bars::phases`], also one line per finished phase with its time.
pub struct Bars {
    current: Mutex<Option<(ProgressBar, String, Instant)>>,
    tty: bool,
    log_done: bool,
    total: AtomicU64,
    done: AtomicU64,
}

/// How long a phase runs before a log (not a terminal) hears of it.
const LOG_AFTER_S: f64 = 1.0;

impl Bars {
    /// For a bake: a bar per phase and a line when each phase is done.
    pub fn phases() -> Self {
        Bars::new(true)
    }

    /// For frames, whose caller prints its own summary line: a bar while a
    /// frame renders, nothing when it is done.
    pub fn frames() -> Self {
        Bars::new(false)
    }

    fn new(log_done: bool) -> Self {
        Bars {
            current: Mutex::new(None),
            tty: std::io::stderr().is_terminal(),
            log_done,
            total: AtomicU64::new(0),
            done: AtomicU64::new(0),
        }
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
                && t.elapsed().as_secs_f64() >= LOG_AFTER_S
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
            if self.log_done {
                eprintln!("{name:>12}: done in {:.2} s", t.elapsed().as_secs_f64());
            }
        }
    }
}
