//! Elementwise ops: ReLU, sigmoid, tanh, and sums (with an optional ReLU).

use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unary {
    Relu,
    Sigmoid,
    Tanh,
}

/// Shape rule of [`Backend::add`](crate::backend::Backend::add): both inputs the same shape.
pub fn add_shape(a: &[usize], b: &[usize]) -> Result<Vec<usize>> {
    if a != b {
        return Err(Error::shape(
            "add",
            format!("b of the same shape as a, {a:?}"),
            format!("{b:?}"),
        ));
    }
    Ok(a.to_vec())
}

/// Shape rule of [`Backend::unary`](crate::backend::Backend::unary): any tensor with no zero
/// dimension; the output has its shape.
pub fn unary_shape(x: &[usize]) -> Result<Vec<usize>> {
    super::tensor_shape("unary", x)?;
    Ok(x.to_vec())
}
