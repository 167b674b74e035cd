//! A context's counters (dispatches, submits, FLOPs, bytes bound) and its per-kernel profile.

#[cfg(feature = "gpu")]
use super::binding::Binding;
#[cfg(feature = "gpu")]
use std::collections::BTreeMap;
#[cfg(feature = "gpu")]
use std::sync::Mutex;
#[cfg(feature = "gpu")]
use std::sync::atomic::{AtomicU64, Ordering};

/// Allocation counters, for tests and for reporting plan memory.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Buffers created over the pool's life.
    pub allocations: u64,
    /// Bytes of every buffer the pool has created (all still alive: the pool never frees).
    pub allocated_bytes: u64,
    /// Acquisitions served from recycled buffers.
    pub reuses: u64,
    /// Bytes currently handed out.
    pub in_use_bytes: u64,
    /// The largest buffer handed out so far (its size class).
    pub largest_bytes: u64,
}

/// Counters over a context's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeviceStats {
    pub pool: PoolStats,
    pub pipelines: usize,
    pub dispatches: u64,
    pub submits: u64,
    /// FLOPs recorded by the conv and graph kernels (2 per multiply-add; elementwise ops,
    /// pooling and copies not counted).
    pub flops: u64,
    /// The sizes of every dispatch's storage bindings, summed: an upper bound of the bytes the
    /// kernels read and write (a binding is counted whole, once per dispatch).
    pub bytes_bound: u64,
}

/// What profiling measured for one kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KernelTime {
    pub dispatches: u64,
    pub seconds: f64,
    /// FLOPs (2 per multiply-add) of the kernel's dispatches, where the executor counts them
    /// (the CPU executor's convs and graph ops); 0 elsewhere.
    pub flops: u64,
}

/// A context's counters and its profile (the [`Recording`](super::recording) part keeps
/// them as it records and submits).
#[cfg(feature = "gpu")]
#[derive(Default)]
pub(super) struct Counters {
    dispatches: AtomicU64,
    submits: AtomicU64,
    flops: AtomicU64,
    bytes_bound: AtomicU64,
    /// Per-kernel (dispatches, wall time) when profiling; `None` when not.
    profile: Mutex<Option<BTreeMap<&'static str, KernelTime>>>,
}

#[cfg(feature = "gpu")]
impl Counters {
    pub(super) fn snapshot(&self, pool: PoolStats, pipelines: usize) -> DeviceStats {
        DeviceStats {
            pool,
            pipelines,
            dispatches: self.dispatches.load(Ordering::Relaxed),
            submits: self.submits.load(Ordering::Relaxed),
            flops: self.flops.load(Ordering::Relaxed),
            bytes_bound: self.bytes_bound.load(Ordering::Relaxed),
        }
    }

    /// Counts the FLOPs of a dispatch just recorded (see [`DeviceStats::flops`]).
    pub(super) fn add_flops(&self, flops: u64) {
        self.flops.fetch_add(flops, Ordering::Relaxed);
    }

    /// Counts one recorded dispatch and the bytes it binds.
    pub(super) fn count_dispatch(&self, storage: &[Binding<'_>]) {
        self.dispatches.fetch_add(1, Ordering::Relaxed);
        let bytes = storage.iter().map(|b| b.bytes).sum();
        self.bytes_bound.fetch_add(bytes, Ordering::Relaxed);
    }

    pub(super) fn count_submit(&self) {
        self.submits.fetch_add(1, Ordering::Relaxed);
    }

    fn profile_lock(
        &self,
    ) -> std::sync::MutexGuard<'_, Option<BTreeMap<&'static str, KernelTime>>> {
        self.profile.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Turns profiling on (totals reset) or off.
    pub(super) fn set_profiling(&self, on: bool) {
        *self.profile_lock() = on.then(BTreeMap::new);
    }

    pub(super) fn profiling(&self) -> bool {
        self.profile_lock().is_some()
    }

    /// Adds one dispatch of `name` taking `seconds`, when profiling.
    pub(super) fn add_time(&self, name: &'static str, seconds: f64) {
        if let Some(entry) = self
            .profile_lock()
            .as_mut()
            .map(|m| m.entry(name).or_default())
        {
            entry.dispatches += 1;
            entry.seconds += seconds;
        }
    }

    /// Per-kernel totals since profiling was turned on, slowest first.
    pub(super) fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        let mut v: Vec<_> = self
            .profile_lock()
            .iter()
            .flatten()
            .map(|(k, t)| (*k, *t))
            .collect();
        v.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
        v
    }
}
