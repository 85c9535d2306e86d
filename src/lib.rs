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

/// The process's peak resident set size in bytes (Linux `VmHWM` in
/// `/proc/self/status`), or 0 where it cannot be read.
pub fn peak_resident_bytes() -> u64 {
    status_kb("VmHWM:").map_or(0, |kb| kb * 1024)
}

fn status_kb(key: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<u64>().ok())
}

/// How much memory a job may use, and who says so.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MemoryLimit {
    /// Bytes.
    pub bytes: u64,
    /// Where the figure comes from, as the words after it in a message
    /// (e.g. `allowed by --max-memory 8G`, `available (MemAvailable)`).
    pub source: String,
}

/// Reads a size: bytes, or a number with a `K`, `M`, `G` or `T` suffix
/// (powers of 1024; a trailing `B` or `iB` is allowed), e.g. `512M`, `8G`,
/// `1.5G`.
pub fn parse_size(text: &str) -> Result<u64> {
    let t = text.trim();
    let upper = t.to_ascii_uppercase();
    let body = upper
        .strip_suffix("IB")
        .or_else(|| upper.strip_suffix('B'))
        .unwrap_or(&upper);
    let (num, unit) = match body.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => (&body[..i], c),
        _ => (body, ' '),
    };
    let scale: u64 = match unit {
        ' ' => 1,
        'K' => 1 << 10,
        'M' => 1 << 20,
        'G' => 1 << 30,
        'T' => 1 << 40,
        _ => bail!("--max-memory {text}: unknown unit (use K, M, G or T)"),
    };
    let v: f64 = num
        .trim()
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite() && *v > 0.0)
        .with_context(|| {
            format!("--max-memory {text}: expected a positive size such as 512M or 8G")
        })?;
    let bytes = v * scale as f64;
    if bytes >= u64::MAX as f64 {
        bail!("--max-memory {text}: too large");
    }
    Ok(bytes.ceil() as u64)
}

/// `bytes` for people: `812 KiB`, `45.2 MiB`, `8.00 GiB`.
pub fn format_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    let units = [
        ("TiB", 1u64 << 40),
        ("GiB", 1 << 30),
        ("MiB", 1 << 20),
        ("KiB", 1 << 10),
    ];
    for (name, size) in units {
        if bytes >= size {
            let v = b / size as f64;
            return if v >= 100.0 {
                format!("{v:.0} {name}")
            } else if v >= 10.0 {
                format!("{v:.1} {name}")
            } else {
                format!("{v:.2} {name}")
            };
        }
    }
    format!("{bytes} B")
}

/// The memory limit of this job: `--max-memory` when given (it replaces
/// what the machine says, in both directions), else the least of what the
/// machine has available (`MemAvailable`), the room left under the
/// process's cgroup limits (`memory.max` minus `memory.current`, cgroup v2,
/// up to the root; cgroup v1's `memory.limit_in_bytes`) and the
/// address-space limit (`ulimit -v`). `None` where none can be read.
pub fn memory_limit(max_memory: Option<&str>) -> Result<Option<MemoryLimit>> {
    if let Some(text) = max_memory {
        return Ok(Some(MemoryLimit {
            bytes: parse_size(text)?,
            source: format!("allowed by --max-memory {text}"),
        }));
    }
    let mut best: Option<MemoryLimit> = None;
    let mut offer = |bytes: Option<u64>, source: &str| {
        if let Some(bytes) = bytes
            && best.as_ref().is_none_or(|b| bytes < b.bytes)
        {
            best = Some(MemoryLimit {
                bytes,
                source: source.to_string(),
            });
        }
    };
    offer(mem_available(), "available (MemAvailable)");
    offer(cgroup_room(), "left under the cgroup memory limit");
    offer(
        address_space_limit(),
        "allowed by the address-space limit (ulimit -v)",
    );
    Ok(best)
}

fn mem_available() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb = s
        .lines()
        .find(|l| l.starts_with("MemAvailable:"))?
        .split_whitespace()
        .nth(1)?
        .parse::<u64>()
        .ok()?;
    Some(kb * 1024)
}

fn read_u64(path: &std::path::Path) -> Option<u64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// The least room (limit minus usage) under the process's cgroup memory
/// limits.
fn cgroup_room() -> Option<u64> {
    use std::path::{Path, PathBuf};
    let root = Path::new("/sys/fs/cgroup");
    let own = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let mut room: Option<u64> = None;
    let mut take = |limit: Option<u64>, usage: Option<u64>| {
        if let Some(limit) = limit {
            let r = limit.saturating_sub(usage.unwrap_or(0));
            room = Some(room.map_or(r, |x: u64| x.min(r)));
        }
    };
    // cgroup v2: "0::/path"; every level up to the root may limit.
    if let Some(rel) = own.lines().find_map(|l| l.strip_prefix("0::")) {
        let mut dir = root.join(rel.trim_start_matches('/'));
        loop {
            take(
                read_u64(&dir.join("memory.max")),
                read_u64(&dir.join("memory.current")),
            );
            if dir.as_path() == root || !dir.pop() || !dir.starts_with(root) {
                break;
            }
        }
    }
    // cgroup v1: the memory controller's own hierarchy.
    if let Some(rel) = own.lines().find_map(|l| {
        let mut f = l.splitn(3, ':');
        let (_, ctl, path) = (f.next()?, f.next()?, f.next()?);
        ctl.split(',').any(|c| c == "memory").then_some(path)
    }) {
        let dir: PathBuf = root.join("memory").join(rel.trim_start_matches('/'));
        let limit = read_u64(&dir.join("memory.limit_in_bytes")).filter(|&l| l < 1 << 60);
        take(limit, read_u64(&dir.join("memory.usage_in_bytes")));
    }
    room
}

/// The soft address-space limit (`ulimit -v`), from `/proc/self/limits`.
fn address_space_limit() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = s.lines().find(|l| l.starts_with("Max address space"))?;
    line.trim_start_matches("Max address space")
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Refuses a job whose estimated peak `need` exceeds `limit`: one line with
/// the estimate (`what` says what it is made of), the limit and its
/// source, and `lower`, the flags that would make it fit.
pub fn check_memory(need: u64, what: &str, limit: Option<&MemoryLimit>, lower: &str) -> Result<()> {
    if let Some(l) = limit
        && need > l.bytes
    {
        let hint = if l.source.contains("--max-memory") {
            String::new()
        } else {
            "; --max-memory SIZE overrides the limit if the estimate is too cautious".to_string()
        };
        bail!(
            "needs about {} of memory at its peak ({what}), more than the {} {}; lower {lower}{hint}",
            format_bytes(need),
            format_bytes(l.bytes),
            l.source
        );
    }
    Ok(())
}

/// The process's resident set size in bytes (Linux `/proc/self/status`),
/// or 0 where it cannot be read.
pub fn resident_bytes() -> u64 {
    status_kb("VmRSS:").map_or(0, |kb| kb * 1024)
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

    #[test]
    fn sizes_read_with_units_and_print_for_people() {
        assert_eq!(parse_size("512M").unwrap(), 512 << 20);
        assert_eq!(parse_size("8G").unwrap(), 8 << 30);
        assert_eq!(parse_size("8gib").unwrap(), 8 << 30);
        assert_eq!(parse_size("1.5K").unwrap(), 1536);
        assert_eq!(parse_size("4096").unwrap(), 4096);
        assert_eq!(parse_size("2TB").unwrap(), 2 << 40);
        for bad in ["", "0", "-1G", "8X", "G", "nan", "1e30T"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
        assert_eq!(format_bytes(512), "512 B");
        assert_eq!(format_bytes(1536), "1.50 KiB");
        assert_eq!(format_bytes(45 << 20), "45.0 MiB");
        assert_eq!(format_bytes(300 << 30), "300 GiB");
    }

    #[test]
    fn the_flag_replaces_what_the_machine_says() {
        let l = memory_limit(Some("1G")).unwrap().unwrap();
        assert_eq!(l.bytes, 1 << 30);
        check_memory(1 << 30, "x", Some(&l), "--cells").unwrap();
        let e = check_memory((1 << 30) + 1, "a lot", Some(&l), "--cells")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "needs about 1.00 GiB of memory at its peak (a lot), more than the 1.00 GiB allowed by --max-memory 1G; lower --cells"
        );
        check_memory(u64::MAX, "x", None, "--cells").unwrap();
        // On Linux the machine says something.
        if cfg!(target_os = "linux") {
            let l = memory_limit(None).unwrap().unwrap();
            assert!(l.bytes > 0, "{l:?}");
        }
    }
}
