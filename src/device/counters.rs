//! A context's counters (dispatches, submits, FLOPs, bytes bound) and its per-kernel profile.

#[cfg(feature = "gpu")]
use super::context::Context;
#[cfg(feature = "gpu")]
use super::recording::Binding;
#[cfg(feature = "gpu")]
use crate::error::Result;
#[cfg(feature = "gpu")]
use std::collections::BTreeMap;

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

#[cfg(feature = "gpu")]
impl Context {
    pub fn stats(&self) -> DeviceStats {
        let (dispatches, submits) = *self.counters.lock().unwrap_or_else(|e| e.into_inner());
        DeviceStats {
            pool: self.pool.stats(),
            pipelines: self.pipelines.len(),
            dispatches,
            submits,
            flops: self.flops.load(std::sync::atomic::Ordering::Relaxed),
            bytes_bound: self.bytes_bound.load(std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// Counts the FLOPs of a dispatch just recorded (see [`DeviceStats::flops`]).
    pub fn add_flops(&self, flops: u64) {
        self.flops
            .fetch_add(flops, std::sync::atomic::Ordering::Relaxed);
    }

    /// Profiling: every dispatch (and copy) is submitted and waited for on its own, and its
    /// wall time added to its kernel's total. This serialises the device, so the figures are
    /// each kernel's cost in isolation (plus one submit's overhead, which is what a CPU
    /// adapter pays anyway); turning it on resets the totals.
    pub fn set_profiling(&self, on: bool) -> Result<()> {
        self.wait()?;
        *self.profile.lock().unwrap_or_else(|e| e.into_inner()) = on.then(BTreeMap::new);
        Ok(())
    }

    /// Per-kernel totals since profiling was turned on, slowest first.
    pub fn profile(&self) -> Vec<(&'static str, KernelTime)> {
        let guard = self.profile.lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<_> = guard.iter().flatten().map(|(k, t)| (*k, *t)).collect();
        v.sort_by(|a, b| b.1.seconds.total_cmp(&a.1.seconds));
        v
    }

    pub(super) fn profile_step(&self, name: &'static str) -> Result<()> {
        if self
            .profile
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_none()
        {
            return Ok(());
        }
        let t0 = std::time::Instant::now();
        self.wait()?;
        let seconds = t0.elapsed().as_secs_f64();
        let mut guard = self.profile.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(entry) = guard.as_mut().map(|m| m.entry(name).or_default()) {
            entry.dispatches += 1;
            entry.seconds += seconds;
        }
        Ok(())
    }

    /// Counts one recorded dispatch and the bytes it binds.
    pub(super) fn count_dispatch(&self, storage: &[Binding<'_>]) {
        self.counters.lock().unwrap_or_else(|e| e.into_inner()).0 += 1;
        self.bytes_bound.fetch_add(
            storage.iter().map(|b| b.bytes).sum(),
            std::sync::atomic::Ordering::Relaxed,
        );
    }
}
