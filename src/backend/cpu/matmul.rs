//! Strided f32 matrix products through the `gemm` crate (packed, SIMD micro-kernels with
//! runtime CPU detection up to AVX-512, threads from the current rayon pool).

use super::SendPtr;

/// A matrix view: element (i, j) at `data[offset + i * rows + j * cols]`.
#[derive(Clone, Copy)]
pub(super) struct View<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    /// Stride between rows.
    pub rows: usize,
    /// Stride between columns.
    pub cols: usize,
}

impl<'a> View<'a> {
    /// Row-major (m x n) with row stride `ld` starting at `offset`.
    pub fn row_major(data: &'a [f32], offset: usize, ld: usize) -> Self {
        Self {
            data,
            offset,
            rows: ld,
            cols: 1,
        }
    }

    /// Checks that an (m x n) window lies inside the data (the product reads it unchecked).
    fn check(&self, m: usize, n: usize, what: &str) {
        if m == 0 || n == 0 {
            return;
        }
        let last = self.offset + (m - 1) * self.rows + (n - 1) * self.cols;
        assert!(
            last < self.data.len(),
            "matmul: {what} ({m} x {n}) reaches {last}, beyond {}",
            self.data.len()
        );
    }
}

/// Products smaller than this many multiply-adds run on one thread: splitting them costs
/// more than it saves.
const PARALLEL_MACS: usize = 1 << 18;

/// `dst = (accumulate ? dst : 0) + a · b` for a (m x k), b (k x n) and dst (m x n) row-major
/// with row stride `ldd` from `dst_offset`; on the pool's threads when `threaded` (and the
/// product is large enough), else on the calling thread.
#[allow(clippy::too_many_arguments)]
pub(super) fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_offset: usize,
    ldd: usize,
    a: View<'_>,
    b: View<'_>,
    accumulate: bool,
    threaded: bool,
) {
    matmul_sum(
        (m, n, k),
        dst,
        dst_offset,
        ldd,
        &[(a, b)],
        accumulate,
        threaded,
    );
}

/// `dst = (accumulate ? dst : 0) + sum_j a_j · b_j`, every a_j (m x k) and b_j (k x n): the
/// taps of a K x 1 conv. When threaded, dst is split once over the threads by its longer side
/// (gemm's own threading splits poorly when one side is short, as the 64-channel convs' 64 rows
/// are) and each thread adds every term into its block, so the threads meet once per sum.
pub(super) fn matmul_sum(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_offset: usize,
    ldd: usize,
    terms: &[(View<'_>, View<'_>)],
    accumulate: bool,
    threaded: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    check_sum_operands((m, n, k), dst.len(), dst_offset, ldd, terms);
    if k == 0 || terms.is_empty() {
        if !accumulate {
            for i in 0..m {
                dst[dst_offset + i * ldd..][..n].fill(0.0);
            }
        }
        return;
    }
    let threads = if threaded && m * n * k * terms.len() >= PARALLEL_MACS {
        rayon::current_num_threads()
    } else {
        1
    };
    let dst_ptr = SendPtr(dst[dst_offset..].as_mut_ptr());
    let ptrs: Vec<(SendConst, SendConst, View<'_>, View<'_>)> = terms
        .iter()
        .map(|&(a, b)| {
            let pa = SendConst(a.data[a.offset..].as_ptr());
            let pb = SendConst(b.data[b.offset..].as_ptr());
            (pa, pb, a, b)
        })
        .collect();
    // One block of the sum on the calling thread: rows r0.., columns c0...
    let block = |rows: (usize, usize), cols: (usize, usize)| {
        // SAFETY: the operands were checked to lie inside their slices; the blocks of one
        // sum write disjoint parts of dst, which aliases no a or b (a `&mut` and shared
        // borrows).
        unsafe { sum_block(dst_ptr, ldd, k, &ptrs, accumulate, rows, cols) }
    };
    if threads < 2 {
        block((0, m), (0, n));
        return;
    }
    let split = |len: usize| {
        let part = len.div_ceil(threads).next_multiple_of(16).min(len);
        (0..len).step_by(part).map(move |s| (s, part.min(len - s)))
    };
    let block = &block;
    rayon::scope(|scope| {
        if n >= m {
            for cs in split(n) {
                scope.spawn(move |_| block((0, m), cs));
            }
        } else {
            for rs in split(m) {
                scope.spawn(move |_| block(rs, (0, n)));
            }
        }
    });
}

/// Panics unless every term is m x k by k x n and dst holds m rows of n at stride `ldd`.
fn check_sum_operands(
    (m, n, k): (usize, usize, usize),
    dst_len: usize,
    dst_offset: usize,
    ldd: usize,
    terms: &[(View<'_>, View<'_>)],
) {
    for (a, b) in terms {
        a.check(m, k, "lhs");
        b.check(k, n, "rhs");
    }
    assert!(
        dst_offset + (m - 1) * ldd + n <= dst_len,
        "matmul: dst ({m} x {n}, stride {ldd}) beyond {dst_len}"
    );
}

/// Adds every term's product into dst's block of rows r0.. and columns c0...
///
/// # Safety
/// Every element read or written must lie inside its allocation, and no other thread may
/// write this block of dst meanwhile.
unsafe fn sum_block(
    dst: SendPtr,
    ldd: usize,
    k: usize,
    terms: &[(SendConst, SendConst, View<'_>, View<'_>)],
    accumulate: bool,
    (r0, rows): (usize, usize),
    (c0, cols): (usize, usize),
) {
    for (j, &(pa, pb, a, b)) in terms.iter().enumerate() {
        // SAFETY: the caller's contract.
        unsafe {
            gemm::gemm(
                rows,
                cols,
                k,
                dst.get().add(r0 * ldd + c0),
                1,
                ldd as isize,
                accumulate || j > 0,
                pa.get().add(r0 * a.rows),
                a.cols as isize,
                a.rows as isize,
                pb.get().add(c0 * b.cols),
                b.cols as isize,
                b.rows as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

#[derive(Clone, Copy)]
struct SendConst(*const f32);
// SAFETY: read only, and the slice outlives the scope.
unsafe impl Send for SendConst {}
unsafe impl Sync for SendConst {}
impl SendConst {
    fn get(self) -> *const f32 {
        self.0
    }
}
