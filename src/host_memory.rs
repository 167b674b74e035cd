//! How much host memory the process may still take: the host's available memory and, where
//! the process runs under an address-space limit (`ulimit -v`, `RLIMIT_AS`), what is left of
//! it. An allocation past either fails; Rust's allocator then aborts the process, so the
//! executors ask here first and refuse the work with [`Error::Limit`] instead.

use std::sync::OnceLock;

use crate::error::{Error, LimitKind, Result};

/// Bytes the process may still allocate, where known: the smaller of the host's available
/// memory (`MemAvailable`) and the address space left under the process's limit.
pub fn available() -> Option<u64> {
    match (mem_available(), address_space_left()) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Asks the C allocator to give the freed memory it keeps back to the system (glibc's
/// `malloc_trim`), after the CPU executor frees buffers to stay under its memory limit: glibc
/// keeps freed blocks below its mmap threshold (up to 32 MiB) resident for reuse, so without
/// this a limit would bound the executor's buffers and not the process. Elsewhere a no-op.
pub fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        unsafe extern "C" {
            fn malloc_trim(pad: usize) -> std::ffi::c_int;
        }
        // SAFETY: malloc_trim takes no pointer and only walks glibc's own heaps, under its
        // own locks; it is safe to call at any time from any thread.
        unsafe {
            malloc_trim(0);
        }
    }
}

/// Refuses `op`'s allocation of `bytes` when the process's address-space limit would not hold
/// it. Without such a limit (the usual case) it reads nothing and passes.
pub fn check(op: &'static str, bytes: u64) -> Result<()> {
    let Some(left) = address_space_left() else {
        return Ok(());
    };
    if bytes <= left {
        return Ok(());
    }
    Err(Error::Limit {
        kind: LimitKind::HostMemory,
        op,
        what: "host memory (bytes) under the process's address-space limit (ulimit -v)",
        needed: bytes,
        limit: left,
    })
}

/// `MemAvailable` of /proc/meminfo, in bytes.
fn mem_available() -> Option<u64> {
    kib_field(
        &std::fs::read_to_string("/proc/meminfo").ok()?,
        "MemAvailable:",
    )
}

/// The address-space limit minus what the process maps now (`VmSize`), when there is a
/// limit.
fn address_space_left() -> Option<u64> {
    let limit = address_space_limit()?;
    let size = kib_field(
        &std::fs::read_to_string("/proc/self/status").ok()?,
        "VmSize:",
    )?;
    Some(limit.saturating_sub(size))
}

/// The soft `Max address space` of /proc/self/limits in bytes; `None` when unlimited or
/// unknown. Read once: a process does not lower its own limit while it runs these models.
fn address_space_limit() -> Option<u64> {
    static LIMIT: OnceLock<Option<u64>> = OnceLock::new();
    *LIMIT.get_or_init(|| {
        let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
        parse_address_space_limit(&limits)
    })
}

fn parse_address_space_limit(limits: &str) -> Option<u64> {
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max address space"))?;
    line.trim_start_matches("Max address space")
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The value of a `Name:   1234 kB` line, in bytes.
fn kib_field(text: &str, name: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(name))?;
    let kib: u64 = line[name.len()..].split_whitespace().next()?.parse().ok()?;
    kib.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_and_sizes_are_read_from_procfs_text() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max stack size            8388608              unlimited            bytes     \n\
                      Max address space         2147483648           unlimited            bytes     \n";
        assert_eq!(parse_address_space_limit(limits), Some(2 << 30));
        let unlimited =
            "Max address space         unlimited            unlimited            bytes\n";
        assert_eq!(parse_address_space_limit(unlimited), None);
        assert_eq!(
            kib_field("VmPeak:\t  100 kB\nVmSize:\t   64 kB\n", "VmSize:"),
            Some(65536)
        );
    }

    #[test]
    fn a_check_without_an_address_space_limit_passes() {
        if address_space_limit().is_none() {
            assert!(check("test", u64::MAX).is_ok());
        }
    }
}
