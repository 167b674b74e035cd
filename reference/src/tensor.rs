//! A host tensor: a shape and a row-major `Vec<f32>`.

use std::fmt;

/// A dense row-major f32 tensor on the host.
#[derive(Clone, PartialEq)]
pub struct HostTensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl HostTensor {
    /// A tensor from its shape and data. Panics when `data.len()` is not the product of the
    /// shape: callers inside this crate construct shapes themselves; user data goes through
    /// [`HostTensor::try_new`].
    pub fn new(shape: impl Into<Vec<usize>>, data: Vec<f32>) -> Self {
        let shape = shape.into();
        Self::try_new(shape.clone(), data).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A tensor from its shape and data, or a message saying how they disagree.
    pub fn try_new(shape: impl Into<Vec<usize>>, data: Vec<f32>) -> Result<Self, String> {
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
            data: vec![0.0; numel],
        }
    }

    /// A tensor whose element at flat index `i` is `f(i)`.
    pub fn from_fn(shape: impl Into<Vec<usize>>, f: impl FnMut(usize) -> f32) -> Self {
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

    pub fn data(&self) -> &[f32] {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    pub fn into_data(self) -> Vec<f32> {
        self.data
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

    pub fn at(&self, index: &[usize]) -> f32 {
        self.data[self.offset(index)]
    }
}

impl fmt::Debug for HostTensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let head: Vec<f32> = self.data.iter().take(6).copied().collect();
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
        assert_eq!(t.strides(), vec![12, 4, 1]);
        assert_eq!(t.offset(&[1, 2, 3]), 23);
        assert_eq!(t.at(&[1, 0, 2]), 14.0);
    }

    #[test]
    fn mismatched_data_is_refused() {
        let err = HostTensor::try_new([2, 3], vec![0.0; 5]).unwrap_err();
        assert!(
            err.contains("6 elements") && err.contains("5 values"),
            "{err}"
        );
    }
}
