//! GPU timestamps around each dispatch, for measuring kernels (`mmgcn tune`) where the
//! adapter has `TIMESTAMP_QUERY`: while a log is open every compute pass writes the
//! timestamps of its start and end into a query set, read back when the log is closed.

/// An open log: the query set and the next free pair.
pub(super) struct TimestampLog {
    set: wgpu::QuerySet,
    /// Queries in the set (two per dispatch).
    capacity: u32,
    next: u32,
}

impl TimestampLog {
    /// A log of room for `dispatches` dispatches.
    pub(super) fn new(device: &wgpu::Device, dispatches: u32) -> Self {
        let capacity = (2 * dispatches).max(2);
        let set = device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("tune timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count: capacity,
        });
        Self {
            set,
            capacity,
            next: 0,
        }
    }

    /// The writes of the next dispatch's pass; None once the log is full (that dispatch is
    /// not timed, and [`TimestampLog::pairs`] says how many were).
    pub(super) fn next_writes(&mut self) -> Option<wgpu::ComputePassTimestampWrites<'_>> {
        if self.next + 2 > self.capacity {
            return None;
        }
        let at = self.next;
        self.next += 2;
        Some(wgpu::ComputePassTimestampWrites {
            query_set: &self.set,
            beginning_of_pass_write_index: Some(at),
            end_of_pass_write_index: Some(at + 1),
        })
    }

    /// The query set and how many of its queries were written.
    pub(super) fn written(&self) -> (&wgpu::QuerySet, u32) {
        (&self.set, self.next)
    }
}

/// Seconds each logged dispatch took, from the raw ticks (begin, end per dispatch) and the
/// queue's nanoseconds per tick.
pub(super) fn dispatch_seconds(ticks: &[u64], period_ns: f32) -> Vec<f64> {
    ticks
        .chunks_exact(2)
        .map(|p| p[1].saturating_sub(p[0]) as f64 * period_ns as f64 * 1e-9)
        .collect()
}
