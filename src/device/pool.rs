//! A pool of device buffers, so that a forward at a shape seen before allocates nothing.
//!
//! Buffers are recycled by (size class, usage). The subtlety is ordering: commands recorded in
//! the open encoder run at the next submit, but `queue.write_buffer` runs *before* that
//! submit. A buffer released while commands that read it are still unsubmitted may therefore
//! be handed to another kernel's output (recorded later in the same encoder, so ordered after
//! the reads), but not to an upload. Each released buffer is tagged with the epoch (count of
//! submits) at which its last use was recorded; uploads only take buffers from earlier epochs.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::counters::PoolStats;
use crate::error::{Error, Result};

/// How the acquired buffer is going to be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reuse {
    /// By commands in the open encoder: any released buffer will do.
    InEncoder,
    /// By the queue (`write_buffer`): only buffers whose last use was submitted.
    ByQueue,
}

type Key = (u64, wgpu::BufferUsages);

struct State {
    free: HashMap<Key, Vec<(wgpu::Buffer, u64)>>,
    /// Number of submits so far.
    epoch: u64,
    /// Commands were recorded since the last submit.
    dirty: bool,
    stats: PoolStats,
}

pub(crate) struct BufferPool {
    device: wgpu::Device,
    max_buffer_size: u64,
    /// A lower limit a test or caller set (0: none), see `Context::cap_buffer_size`.
    cap: std::sync::atomic::AtomicU64,
    state: Mutex<State>,
}

/// Sizes are rounded up to a class so that slightly different shapes share buffers; classes
/// are 256-byte multiples below 64 KiB, then 1/8 steps of each power of two (waste <= 12.5%).
fn size_class(bytes: u64) -> u64 {
    let bytes = bytes.max(16);
    if bytes <= 65536 {
        return bytes.div_ceil(256) * 256;
    }
    let step = (1u64 << (63 - bytes.leading_zeros())) / 8;
    bytes.div_ceil(step) * step
}

impl BufferPool {
    pub(crate) fn new(device: wgpu::Device, max_buffer_size: u64) -> Arc<Self> {
        Arc::new(Self {
            device,
            max_buffer_size,
            cap: 0.into(),
            state: Mutex::new(State {
                free: HashMap::new(),
                epoch: 1,
                dirty: false,
                stats: PoolStats::default(),
            }),
        })
    }

    /// The largest buffer this pool makes: the device's limit or the cap below it.
    pub(crate) fn max_buffer_size(&self) -> u64 {
        match self.cap.load(std::sync::atomic::Ordering::Relaxed) {
            0 => self.max_buffer_size,
            cap => cap.min(self.max_buffer_size),
        }
    }

    /// Behave as a device whose buffers hold at most `bytes` (0 lifts the cap).
    pub(crate) fn cap_buffer_size(&self, bytes: u64) {
        self.cap.store(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic elsewhere while holding the lock leaves plain counters: still usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A buffer of at least `bytes` bytes with `usage`.
    pub(crate) fn acquire(
        self: &Arc<Self>,
        bytes: u64,
        usage: wgpu::BufferUsages,
        reuse: Reuse,
        label: &str,
    ) -> Result<PooledBuffer> {
        let class = size_class(bytes);
        let limit = self.max_buffer_size();
        if class > limit {
            return Err(Error::Limit {
                kind: crate::error::LimitKind::Buffer,
                op: "buffer allocation",
                what: "a buffer (bytes; the device's max_buffer_size)",
                needed: class,
                limit,
            });
        }
        let key = (class, usage);
        let mut st = self.lock();
        let epoch = st.epoch;
        let recycled = st.free.get_mut(&key).and_then(|list| {
            let pos = list
                .iter()
                .rposition(|(_, e)| reuse == Reuse::InEncoder || *e < epoch)?;
            Some(list.swap_remove(pos).0)
        });
        let buffer = match recycled {
            Some(b) => {
                st.stats.reuses += 1;
                b
            }
            None => {
                st.stats.allocations += 1;
                st.stats.allocated_bytes += class;
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: class,
                    usage,
                    mapped_at_creation: false,
                })
            }
        };
        st.stats.in_use_bytes += class;
        st.stats.largest_bytes = st.stats.largest_bytes.max(class);
        Ok(PooledBuffer {
            buffer: Some(buffer),
            key,
            pool: Arc::clone(self),
        })
    }

    fn release(&self, key: Key, buffer: wgpu::Buffer) {
        let mut st = self.lock();
        // With nothing recorded since the last submit, every use of this buffer is submitted.
        let tag = if st.dirty { st.epoch } else { st.epoch - 1 };
        st.stats.in_use_bytes -= key.0;
        st.free.entry(key).or_default().push((buffer, tag));
    }

    pub(crate) fn mark_recorded(&self) {
        self.lock().dirty = true;
    }

    pub(crate) fn mark_submitted(&self) {
        let mut st = self.lock();
        st.epoch += 1;
        st.dirty = false;
    }

    pub(crate) fn stats(&self) -> PoolStats {
        self.lock().stats
    }
}

/// A buffer on loan from the pool; it goes back when dropped.
pub struct PooledBuffer {
    buffer: Option<wgpu::Buffer>,
    key: Key,
    pool: Arc<BufferPool>,
}

impl PooledBuffer {
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buffer
            .as_ref()
            .expect("PooledBuffer used after release")
    }

    /// Size of the underlying buffer (its size class, at least what was asked for).
    pub fn capacity(&self) -> u64 {
        self.key.0
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        if let Some(b) = self.buffer.take() {
            self.pool.release(self.key, b);
        }
    }
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PooledBuffer({} bytes)", self.key.0)
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_round_up_with_bounded_waste() {
        assert_eq!(size_class(1), 256);
        assert_eq!(size_class(256), 256);
        assert_eq!(size_class(257), 512);
        for bytes in [65537u64, 100_000, 1 << 20, (1 << 20) + 1, 123_456_789] {
            let c = size_class(bytes);
            assert!(
                c >= bytes && (c - bytes) as f64 <= bytes as f64 * 0.125,
                "{bytes} -> {c}"
            );
        }
    }
}
