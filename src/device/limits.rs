//! What a context may run: the adapter's limits (bindings, workgroups) and the loop budget
//! of software adapters, checked before a dispatch is recorded.

use std::sync::atomic::{AtomicU64, Ordering};

use super::adapter::AdapterSummary;
use super::binding::Binding;
use super::family::LimitCeiling;
use super::pipeline::Kernel;
use crate::error::LimitKind;
use crate::error::{Error, Result};

/// llvmpipe (lavapipe's compiler, gallivm) gives every shader invocation one loop counter
/// shared by all of its loops, starting at 65,535 (`LP_MAX_TGSI_LOOP_ITERATIONS`) and taken
/// down by each iteration of any loop; at zero every loop exits early, silently. SIMD lanes
/// that branch apart run both branches' loops, so those count together too. Measured here:
/// a loop of 100,000 iterations stops at 65,535; nested loops stop at the same total.
pub const LAVAPIPE_LOOP_ITERATIONS: u64 = 65_535;

/// The old name of [`LAVAPIPE_LOOP_ITERATIONS`], kept for one release.
#[deprecated(note = "renamed LAVAPIPE_LOOP_ITERATIONS")]
pub const LLVMPIPE_LOOP_ITERATIONS: u64 = LAVAPIPE_LOOP_ITERATIONS;

/// The budget the ops plan for on the fallback adapter (and any CPU-type one): lavapipe's
/// counter less a margin for loops the shader compilers may add that the ops' own counts
/// leave out.
pub const FALLBACK_LOOP_BUDGET: u64 = LAVAPIPE_LOOP_ITERATIONS - 4_096;

/// The old name of [`FALLBACK_LOOP_BUDGET`], kept for one release.
#[deprecated(note = "renamed FALLBACK_LOOP_BUDGET")]
pub const SOFTWARE_LOOP_BUDGET: u64 = FALLBACK_LOOP_BUDGET;

/// The loop budget of an adapter: llvmpipe's counter on CPU-type adapters (Mesa's lavapipe;
/// other software Vulkan drivers are treated alike, to be safe), none on hardware.
fn loop_budget_of(summary: &AdapterSummary) -> u64 {
    let software = summary.device_type == wgpu::DeviceType::Cpu
        || summary.name.contains("llvmpipe")
        || summary.driver.contains("llvmpipe");
    if software { FALLBACK_LOOP_BUDGET } else { 0 }
}

impl LimitCeiling {
    /// `adapter`'s limits, each no higher than this ceiling's (and no lower than the
    /// adapter's where the limit is a minimum, such as an offset alignment).
    pub fn apply(self, adapter: wgpu::Limits) -> wgpu::Limits {
        match self {
            Self::Adapter => adapter,
            Self::H100 => adapter.clone().or_worse_values_from(&wgpu::Limits {
                max_compute_workgroup_storage_size: 48 << 10,
                max_compute_invocations_per_workgroup: 1024,
                max_compute_workgroup_size_x: 1024,
                max_compute_workgroup_size_y: 1024,
                max_compute_workgroup_size_z: 64,
                max_compute_workgroups_per_dimension: 65_535,
                max_uniform_buffer_binding_size: 64 << 10,
                max_immediate_size: 256,
                ..adapter
            }),
        }
    }
}

/// The limits a context checks every dispatch against: the adapter's (under the ceiling it
/// was opened with), and the lower caps a caller or test may set.
pub(super) struct Bounds {
    pub(super) limits: wgpu::Limits,
    /// A lower storage-binding limit than the adapter's, when set (0: none).
    binding_cap: AtomicU64,
    /// Loop iterations one invocation may run in all; 0: none.
    loop_budget: AtomicU64,
    /// The adapter's own loop budget (0: none), which a cap never raises.
    own_budget: u64,
}

impl Bounds {
    pub(super) fn new(limits: wgpu::Limits, adapter: &AdapterSummary) -> Self {
        let own_budget = loop_budget_of(adapter);
        Self {
            limits,
            binding_cap: AtomicU64::new(0),
            loop_budget: AtomicU64::new(own_budget),
            own_budget,
        }
    }

    /// An error unless a workgroup of `invocations` using `bytes` of workgroup memory fits
    /// the adapter's limits (validation does not check the memory; a kernel over it fails
    /// at dispatch, or worse, silently).
    pub(super) fn check_workgroup(
        &self,
        op: &'static str,
        invocations: u32,
        bytes: u32,
    ) -> Result<()> {
        let l = &self.limits;
        let checks = [
            (
                "invocations per workgroup",
                invocations,
                l.max_compute_invocations_per_workgroup,
            ),
            (
                "workgroup storage bytes",
                bytes,
                l.max_compute_workgroup_storage_size,
            ),
        ];
        for (what, needed, limit) in checks {
            if needed > limit {
                return Err(Error::Limit {
                    kind: crate::error::LimitKind::Workgroup,
                    op,
                    what,
                    needed: needed as u64,
                    limit: limit as u64,
                });
            }
        }
        Ok(())
    }

    pub(super) fn storage_offset_alignment(&self) -> u64 {
        self.limits.min_storage_buffer_offset_alignment as u64
    }

    pub(super) fn max_binding_size(&self) -> u64 {
        match self.binding_cap.load(Ordering::Relaxed) {
            0 => self.limits.max_storage_buffer_binding_size,
            cap => cap.min(self.limits.max_storage_buffer_binding_size),
        }
    }

    /// Behave as an adapter whose storage bindings hold at most `bytes` (e.g. WebGPU's default
    /// 128 MiB on a large GPU), so work that must split to fit can be checked anywhere.
    pub(super) fn cap_binding_size(&self, bytes: u64) {
        self.binding_cap.store(bytes, Ordering::Relaxed);
    }

    /// How many loop iterations (all loops together, every branch counted) one kernel
    /// invocation may run before the adapter cuts its loops short, or `None` where there is no
    /// such limit. Every op counts its kernel's iterations ([`Self::check_loop_trips`]) and
    /// splits its work, or refuses, rather than return a silently truncated sum.
    pub(super) fn loop_budget(&self) -> Option<u64> {
        match self.loop_budget.load(Ordering::Relaxed) {
            0 => None,
            b => Some(b),
        }
    }

    /// Behave as an adapter whose invocations may run at most `trips` loop iterations (lower
    /// than the adapter's own budget only), so that work which splits to fit can be tested at
    /// small sizes.
    pub(super) fn cap_loop_budget(&self, trips: u64) {
        let own = self.own_budget;
        let cap = if own == 0 { trips } else { trips.min(own) };
        self.loop_budget.store(cap, Ordering::Relaxed);
    }

    /// Refuses a dispatch whose invocations would run more than [`Self::loop_budget`] loop
    /// iterations (the op's own count of its kernel's loops).
    pub(super) fn check_loop_trips(&self, op: &'static str, trips: u64) -> Result<()> {
        match self.loop_budget() {
            Some(limit) if trips > limit => Err(Error::Limit {
                kind: crate::error::LimitKind::LoopBudget,
                op,
                what: "loop iterations per kernel invocation",
                needed: trips,
                limit,
            }),
            _ => Ok(()),
        }
    }

    /// Splits `groups` workgroups of a 1D kernel over x and y so neither exceeds the
    /// per-dimension limit; the kernel computes `id = gid.x + gid.y * num_workgroups.x * WG`.
    pub(super) fn grid_1d(&self, op: &'static str, groups: u64) -> Result<[u32; 3]> {
        let max = self.limits.max_compute_workgroups_per_dimension as u64;
        let x = groups.min(max).max(1);
        let y = groups.div_ceil(x);
        if y > max {
            return Err(Error::Limit {
                kind: crate::error::LimitKind::Workgroup,
                op,
                what: "workgroups",
                needed: groups,
                limit: max * max,
            });
        }
        Ok([x as u32, y as u32, 1])
    }

    /// Refuses a dispatch whose bindings or grid are beyond the adapter's limits.
    pub(super) fn check_dispatch(
        &self,
        kernel: &Kernel,
        storage: &[Binding<'_>],
        workgroups: [u32; 3],
    ) -> Result<()> {
        let max_binding = self.max_binding_size();
        if let Some(b) = storage.iter().find(|b| b.bytes > max_binding) {
            return Err(Error::Limit {
                kind: LimitKind::StorageBinding,
                op: kernel.name,
                what: "a storage binding",
                needed: b.bytes,
                limit: max_binding,
            });
        }
        let max_groups = self.limits.max_compute_workgroups_per_dimension;
        if let Some(&g) = workgroups.iter().find(|&&g| g > max_groups) {
            return Err(Error::Limit {
                kind: LimitKind::Workgroup,
                op: kernel.name,
                what: "workgroups along one dimension",
                needed: g as u64,
                limit: max_groups as u64,
            });
        }
        Ok(())
    }
}
