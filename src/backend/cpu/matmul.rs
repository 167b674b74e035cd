//! Strided f32 matrix products through the `gemm` crate (packed, SIMD micro-kernels with
//! runtime CPU detection up to AVX-512, threads from the current rayon pool).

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
/// with row stride `ldd` from `dst_offset`.
#[allow(clippy::too_many_arguments)]
pub(super) fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_offset: usize,
    ldd: usize,
    a: View<'_>,
    b: View<'_>,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    a.check(m, k, "lhs");
    b.check(k, n, "rhs");
    assert!(
        dst_offset + (m - 1) * ldd + n <= dst.len(),
        "matmul: dst ({m} x {n}, stride {ldd}) beyond {}",
        dst.len()
    );
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                dst[dst_offset + i * ldd..][..n].fill(0.0);
            }
        }
        return;
    }
    let threads = if m * n * k >= PARALLEL_MACS {
        rayon::current_num_threads()
    } else {
        1
    };
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every element read or written lies inside its slice (checked above); dst does
    // not alias a or b (a `&mut` and two `&` borrows).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr().add(dst_offset),
            1,
            ldd as isize,
            accumulate,
            a.data.as_ptr().add(a.offset),
            a.cols as isize,
            a.rows as isize,
            b.data.as_ptr().add(b.offset),
            b.cols as isize,
            b.rows as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}
