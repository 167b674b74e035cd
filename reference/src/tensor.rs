//! A host tensor: a shape and a row-major `Vec` of f32 (what the runtime's executors store)
//! or f64 (what the reference computes in).

use std::fmt;

/// The element types a [`HostTensor`] holds: f32 and f64, each convertible through f64
/// (exactly from f32, rounded to nearest into f32).
pub trait Element:
    Copy + Default + PartialEq + PartialOrd + fmt::Debug + Send + Sync + 'static
{
    /// The value as f64 (exact).
    fn to_f64(self) -> f64;
    /// `v` rounded to the nearest value of this type.
    fn from_f64(v: f64) -> Self;
}

impl Element for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

impl Element for f64 {
    fn to_f64(self) -> f64 {
        self
    }
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// A dense row-major tensor on the host, of f32 unless said otherwise.
#[derive(Clone, PartialEq)]
pub struct HostTensor<E = f32> {
    shape: Vec<usize>,
    data: Vec<E>,
}

impl HostTensor<f32> {
    /// Seeded uniform values in [-scale, scale) (xorshift64, 24-bit mantissas): the same
    /// tensor for the same seed everywhere, for checks and measurements.
    pub fn seeded_uniform(shape: impl Into<Vec<usize>>, seed: u64, scale: f32) -> Self {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        Self::from_fn(shape, |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
    }
}

impl<E: Element> HostTensor<E> {
    /// A tensor from its shape and data. Panics when `data.len()` is not the product of the
    /// shape: callers inside this crate construct shapes themselves; user data goes through
    /// [`HostTensor::try_new`].
    pub fn new(shape: impl Into<Vec<usize>>, data: Vec<E>) -> Self {
        let shape = shape.into();
        Self::try_new(shape.clone(), data).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A tensor from its shape and data, or a message saying how they disagree.
    pub fn try_new(shape: impl Into<Vec<usize>>, data: Vec<E>) -> Result<Self, String> {
        let shape = shape.into();
        let numel: usize = shape.iter().product();
        if numel != data.len() {
            return Err(format!(
                "shape {shape:?} holds {numel} elements but {} values were given",
                data.len()
            ));
        }
        Ok(Self { shape, data })
    }

    /// A tensor of zeros.
    pub fn zeros(shape: impl Into<Vec<usize>>) -> Self {
        let shape = shape.into();
        let numel = shape.iter().product();
        Self {
            shape,
            data: vec![E::default(); numel],
        }
    }

    /// A tensor whose element at flat index `i` is `f(i)`.
    pub fn from_fn(shape: impl Into<Vec<usize>>, f: impl FnMut(usize) -> E) -> Self {
        let shape = shape.into();
        let numel = shape.iter().product();
        Self {
            shape,
            data: (0..numel).map(f).collect(),
        }
    }

    /// The shape as (N, C, T, V); panics (naming `what`) on another rank: the ops call it on
    /// shapes their callers have checked.
    pub fn dims4(&self, what: &str) -> [usize; 4] {
        match *self.shape() {
            [n, c, t, v] => [n, c, t, v],
            _ => panic!("{what}: expected (N, C, T, V), found {:?}", self.shape()),
        }
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn data(&self) -> &[E] {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut [E] {
        &mut self.data
    }

    pub fn into_data(self) -> Vec<E> {
        self.data
    }

    /// The same values as another element type: exact into f64, rounded to nearest into f32.
    pub fn cast<F: Element>(&self) -> HostTensor<F> {
        HostTensor {
            shape: self.shape.clone(),
            data: self.data.iter().map(|&v| F::from_f64(v.to_f64())).collect(),
        }
    }

    /// Items `start .. start + len` along the first axis (windows of a batch), copied.
    /// Panics when the range is outside the tensor.
    pub fn batch(&self, start: usize, len: usize) -> Self {
        let per = self.numel() / self.shape[0].max(1);
        let mut shape = self.shape.clone();
        shape[0] = len;
        Self::new(shape, self.data[start * per..(start + len) * per].to_vec())
    }

    pub fn numel(&self) -> usize {
        self.data.len()
    }

    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    /// The same data under another shape of the same element count.
    pub fn reshape(self, shape: impl Into<Vec<usize>>) -> Result<Self, String> {
        Self::try_new(shape, self.data)
    }

    /// Row-major strides of the shape.
    pub fn strides(&self) -> Vec<usize> {
        let mut strides = vec![1; self.shape.len()];
        for i in (0..self.shape.len().saturating_sub(1)).rev() {
            strides[i] = strides[i + 1] * self.shape[i + 1];
        }
        strides
    }

    /// Flat index of a multi-index (debug-checked).
    pub fn offset(&self, index: &[usize]) -> usize {
        debug_assert_eq!(index.len(), self.shape.len());
        let mut off = 0;
        for (i, (&ix, &dim)) in index.iter().zip(&self.shape).enumerate() {
            debug_assert!(
                ix < dim,
                "index {index:?} out of shape {:?} at axis {i}",
                self.shape
            );
            off = off * dim + ix;
        }
        off
    }

    pub fn at(&self, index: &[usize]) -> E {
        self.data[self.offset(index)]
    }
}

impl<E: Element> fmt::Debug for HostTensor<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let head: Vec<E> = self.data.iter().take(6).copied().collect();
        write!(f, "HostTensor {{ shape: {:?}, data: {head:?}", self.shape)?;
        if self.data.len() > 6 {
            write!(f, " ... ({} values)", self.data.len())?;
        }
        write!(f, " }}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_and_strides_are_row_major() {
        let t = HostTensor::from_fn([2, 3, 4], |i| i as f32);
        assert_eq!(t.cast::<f64>().cast::<f32>(), t);
        assert_eq!(t.strides(), vec![12, 4, 1]);
        assert_eq!(t.offset(&[1, 2, 3]), 23);
        assert_eq!(t.at(&[1, 0, 2]), 14.0);
    }

    #[test]
    fn mismatched_data_is_refused() {
        let err = HostTensor::try_new([2, 3], vec![0.0f32; 5]).unwrap_err();
        assert!(
            err.contains("6 elements") && err.contains("5 values"),
            "{err}"
        );
    }
}
