//! Buffers of the CPU executor: f32 vectors recycled by capacity (a request takes the
//! smallest free vector of at least its length and at most twice it), so that a forward at an
//! (N, T) seen before allocates nothing (the same role as the GPU executor's buffer pool).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Counters over an arena's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ArenaStats {
    /// Vectors newly allocated.
    pub allocations: u64,
    /// Requests served by a recycled vector.
    pub reuses: u64,
    /// Bytes of every vector the arena holds now, in use or free (less what
    /// `release_free` returned to the allocator).
    pub allocated_bytes: u64,
}

/// How much larger than a request a recycled vector may be (see [`Arena::take`]).
const FIT: usize = 2;

#[derive(Default)]
pub(super) struct Arena {
    /// Free vectors by capacity.
    free: Mutex<BTreeMap<usize, Vec<Vec<f32>>>>,
    allocations: AtomicU64,
    reuses: AtomicU64,
    bytes: AtomicU64,
    /// Bytes of the vectors handed out and not yet given back (held by tensors and scratch).
    held: AtomicU64,
    poison: AtomicBool,
}

impl Arena {
    /// A vector of exactly `len` elements: recycled (stale contents) or new (zeros); NaN
    /// throughout when poisoning, so that an element an op forgets to write fails a test.
    /// A recycled one is the smallest free vector of at least `len` and at most
    /// [`FIT`] times that capacity: a layer's buffer serves the next layer's slightly
    /// smaller or larger tensor instead of each size keeping vectors of its own.
    pub(super) fn take(&self, len: usize) -> Vec<f32> {
        if len == 0 {
            return Vec::new();
        }
        // No entry is ever empty (the last vector taken removes its entry), so the first
        // capacity in range fits.
        let recycled = {
            let mut free = self.free_list();
            let cap = free
                .range(len..=len.saturating_mul(FIT))
                .next()
                .map(|(&cap, _)| cap);
            cap.and_then(|cap| {
                let vs = free.get_mut(&cap)?;
                let v = vs.pop();
                if vs.is_empty() {
                    free.remove(&cap);
                }
                v
            })
        };
        let mut v = match recycled {
            Some(mut v) => {
                self.reuses.fetch_add(1, Ordering::Relaxed);
                // Within its capacity: no allocation, and stale contents are allowed.
                if v.len() > len {
                    v.truncate(len);
                } else {
                    v.resize(len, 0.0);
                }
                v
            }
            None => {
                self.allocations.fetch_add(1, Ordering::Relaxed);
                self.bytes.fetch_add(4 * len as u64, Ordering::Relaxed);
                vec![0.0; len]
            }
        };
        self.held
            .fetch_add(4 * v.capacity() as u64, Ordering::Relaxed);
        if self.poison.load(Ordering::Relaxed) {
            v.fill(f32::NAN);
        }
        v
    }

    pub(super) fn give(&self, v: Vec<f32>) {
        if v.capacity() == 0 {
            return;
        }
        self.held
            .fetch_sub(4 * v.capacity() as u64, Ordering::Relaxed);
        self.free_list().entry(v.capacity()).or_default().push(v);
    }

    /// Bytes held by live tensors and scratch (not the free vectors kept for reuse).
    pub(super) fn held_bytes(&self) -> u64 {
        self.held.load(Ordering::Relaxed)
    }

    fn free_list(&self) -> std::sync::MutexGuard<'_, BTreeMap<usize, Vec<Vec<f32>>>> {
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Bytes of the free vectors kept for reuse.
    pub(super) fn free_bytes(&self) -> u64 {
        bytes_of(&self.free_list())
    }

    /// Returns free vectors to the allocator, the largest first, until at most `keep` bytes
    /// of them are left (they count against the memory limit; releasing all of them would
    /// make the next ops allocate again what they could have reused).
    pub(super) fn release_free(&self, keep: u64) {
        let mut free = self.free_list();
        let mut lens: Vec<usize> = free.keys().copied().collect();
        lens.sort_unstable_by(|a, b| b.cmp(a));
        let before = bytes_of(&free);
        let mut left = before;
        for len in lens {
            let Some(vs) = free.get_mut(&len) else {
                continue;
            };
            while left > keep && vs.pop().is_some() {
                left -= 4 * len as u64;
                self.bytes.fetch_sub(4 * len as u64, Ordering::Relaxed);
            }
            if vs.is_empty() {
                free.remove(&len);
            }
            if left <= keep {
                break;
            }
        }
        drop(free);
        if left < before {
            // Freed, but glibc would keep most of it resident for its next allocations: the
            // limit is to bound the process, not only the arena.
            crate::host_memory::return_freed_memory();
        }
    }

    pub(super) fn set_poison(&self, on: bool) {
        self.poison.store(on, Ordering::Relaxed);
    }

    pub(super) fn stats(&self) -> ArenaStats {
        ArenaStats {
            allocations: self.allocations.load(Ordering::Relaxed),
            reuses: self.reuses.load(Ordering::Relaxed),
            allocated_bytes: self.bytes.load(Ordering::Relaxed),
        }
    }
}

/// Bytes of the vectors in a free list.
fn bytes_of(free: &BTreeMap<usize, Vec<Vec<f32>>>) -> u64 {
    free.iter()
        .map(|(len, vs)| 4 * (len * vs.len()) as u64)
        .sum()
}

/// A tensor's storage: goes back to its arena when the last tensor holding it is dropped.
pub(super) struct Storage {
    data: Vec<f32>,
    /// Weights held in a kernel's packed layout instead of `data` (which is then empty).
    packed: Option<PackedOnly>,
    arena: Arc<Arena>,
}

impl Storage {
    pub(super) fn new(data: Vec<f32>, arena: Arc<Arena>) -> Self {
        Self {
            data,
            packed: None,
            arena,
        }
    }

    pub(super) fn packed_only(packed: PackedOnly, arena: Arc<Arena>) -> Self {
        Self {
            data: Vec::new(),
            packed: Some(packed),
            arena,
        }
    }

    /// The row-major data: for packed-only weights, rebuilt from the packed copy on the
    /// first read (and kept from then on).
    pub(super) fn data(&self) -> &[f32] {
        match &self.packed {
            Some(p) => p.unpacked.get_or_init(|| (p.unpack)(&p.packed)),
            None => &self.data,
        }
    }

    pub(super) fn packed(&self) -> Option<&PackedOnly> {
        self.packed.as_ref()
    }

    /// Floats of the row-major vector itself (0 for packed-only weights; tests).
    #[cfg(test)]
    pub(super) fn row_major_len(&self) -> usize {
        self.data.len()
    }
}

/// Rebuilds row-major weights from their packed copy.
type Unpack = Box<dyn Fn(&[f32]) -> Vec<f32> + Send + Sync>;

/// Weights that exist only in one kernel's packed layout: what the kernel reads, and how to
/// get the row-major data back for anything else (exactly: the packings are permutations).
pub(super) struct PackedOnly {
    /// The packing's name, as `Cpu::packed_weights` keys it.
    pub kind: &'static str,
    pub packed: Arc<AlignedVec>,
    unpack: Unpack,
    unpacked: std::sync::OnceLock<Vec<f32>>,
}

impl PackedOnly {
    pub(super) fn new(
        kind: &'static str,
        packed: AlignedVec,
        unpack: impl Fn(&[f32]) -> Vec<f32> + Send + Sync + 'static,
    ) -> Self {
        Self {
            kind,
            packed: Arc::new(packed),
            unpack: Box::new(unpack),
            unpacked: std::sync::OnceLock::new(),
        }
    }

    /// Whether the row-major data was ever rebuilt (tests).
    #[cfg(test)]
    pub(super) fn was_unpacked(&self) -> bool {
        self.unpacked.get().is_some()
    }
}

impl Drop for Storage {
    fn drop(&mut self) {
        self.arena.give(std::mem::take(&mut self.data));
    }
}

/// Bytes a vector load of the AVX-512 kernels reads: one cache line.
const LINE_BYTES: usize = 64;

/// `len` floats starting on a cache line, for buffers the kernels read as whole 64-byte
/// vectors (packed weights). A `Vec<f32>` that large comes from `mmap` at 16 bytes past a
/// page, so every such load would straddle two lines: conv3d's weight loads did, and aligning
/// them made MMGCN's conv3 0.92x as long (median over 8 interleaved pairs of runs, each
/// run's best of 4 forwards).
pub(super) struct AlignedVec {
    buf: Vec<f32>,
    start: usize,
    len: usize,
}

impl AlignedVec {
    /// `len` zeros, the first at a multiple of 64 bytes.
    pub(super) fn zeroed(len: usize) -> Self {
        let pad = LINE_BYTES / 4 - 1;
        let buf = vec![0.0; len + pad];
        let start = buf.as_ptr().align_offset(LINE_BYTES).min(pad);
        Self { buf, start, len }
    }
}

impl std::ops::Deref for AlignedVec {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.buf[self.start..self.start + self.len]
    }
}

impl std::ops::DerefMut for AlignedVec {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Releasing down to a budget returns the largest free vectors first and keeps the
    /// rest for reuse; a budget of 0 returns them all.
    #[test]
    fn release_returns_the_largest_free_vectors_first() {
        let arena = Arena::default();
        let vs: Vec<Vec<f32>> = [1000, 10, 10, 500, 20]
            .iter()
            .map(|&n| arena.take(n))
            .collect();
        vs.into_iter().for_each(|v| arena.give(v));
        assert_eq!(arena.free_bytes(), 4 * 1540);
        arena.release_free(4 * 600);
        // 1000 went first; then 500 still fits under 600 with the small ones (540).
        assert_eq!(arena.free_bytes(), 4 * 540);
        assert_eq!(arena.stats().allocated_bytes, 4 * 540);
        let again = arena.take(500);
        assert_eq!(arena.stats().allocations, 5, "the 500 kept was reused");
        arena.give(again);
        arena.release_free(0);
        assert_eq!((arena.free_bytes(), arena.stats().allocated_bytes), (0, 0));
    }

    /// A free vector serves a request up to `FIT` times smaller, the smallest that fits
    /// first; a request beyond every free capacity allocates.
    #[test]
    fn a_request_takes_the_smallest_free_vector_that_fits() {
        let arena = Arena::default();
        let (big, small) = (arena.take(100), arena.take(70));
        arena.give(big);
        arena.give(small);
        let a = arena.take(60);
        assert_eq!((a.len(), a.capacity()), (60, 70), "the smallest that fits");
        let b = arena.take(40);
        assert_eq!(
            arena.stats().allocations,
            3,
            "100 is over 2 x 40: a new vector"
        );
        let c = arena.take(55);
        assert_eq!((c.len(), c.capacity()), (55, 100));
        assert_eq!(arena.stats().reuses, 2);
        assert_eq!(arena.held_bytes(), 4 * (70 + 40 + 100));
        for v in [a, b, c] {
            arena.give(v);
        }
        assert_eq!(arena.held_bytes(), 0);
        let d = arena.take(80);
        assert_eq!(
            (d.len(), d.capacity()),
            (80, 100),
            "grown within its capacity"
        );
    }

    #[test]
    fn aligned_vectors_start_on_a_cache_line() {
        for len in [1, 15, 16, 17, 1000, 300_000] {
            let mut v = AlignedVec::zeroed(len);
            assert_eq!(v.len(), len);
            assert_eq!(v.as_ptr() as usize % LINE_BYTES, 0, "len {len}");
            assert!(v.iter().all(|&x| x == 0.0));
            v[len - 1] = 1.0;
            assert_eq!(v[len - 1], 1.0);
        }
    }
}
