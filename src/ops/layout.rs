//! Layout ops: reshapes, concatenation along channels and channel windows.

use crate::error::{Error, Result};

/// Output shape of [`Backend::concat_channels`](crate::backend::Backend::concat_channels): inputs (N, C_i, ...rest) with one N and one rest.
pub fn concat_shape(shapes: &[&[usize]]) -> Result<Vec<usize>> {
    const OP: &str = "concat_channels";
    let first = *shapes
        .first()
        .ok_or_else(|| Error::shape(OP, "at least one input", "none"))?;
    if first.len() < 2 {
        return Err(Error::shape(
            OP,
            "inputs of shape (N, C, ...)",
            format!("{first:?}"),
        ));
    }
    for s in &shapes[1..] {
        if s.len() != first.len() || s[0] != first[0] || s[2..] != first[2..] {
            return Err(Error::shape(
                OP,
                format!("inputs like {first:?} in every axis but 1"),
                format!("{s:?}"),
            ));
        }
    }
    let mut out = first.to_vec();
    out[1] = shapes.iter().map(|s| s[1]).sum();
    Ok(out)
}

/// Output shape of [`Backend::narrow_channels`](crate::backend::Backend::narrow_channels): x (N, C, ...rest) -> (N, len, ...rest), start + len <= C.
pub fn narrow_shape(x: &[usize], start: usize, len: usize) -> Result<Vec<usize>> {
    if x.len() < 2 || len == 0 || start + len > x[1] {
        return Err(Error::shape(
            "narrow_channels",
            format!("a tensor (N, C, ...) with C >= {start} + {len} (and len >= 1)"),
            format!("{x:?}"),
        ));
    }
    let mut out = x.to_vec();
    out[1] = len;
    Ok(out)
}

/// Shape rule of [`Backend::concat_residual`](crate::backend::Backend::concat_residual): the
/// concatenation's, and a residual (if any) of that shape.
pub fn concat_residual_shape(
    shapes: &[&[usize]],
    residual: Option<&[usize]>,
) -> Result<Vec<usize>> {
    let out = concat_shape(shapes)?;
    super::expect_shape("concat_residual", "residual", residual, &out)?;
    Ok(out)
}

/// Shape rule of [`Backend::reshape`](crate::backend::Backend::reshape): a shape of as many
/// elements, none of its dimensions zero.
pub fn reshape_shape(x: &[usize], shape: &[usize]) -> Result<Vec<usize>> {
    let numel: usize = x.iter().product();
    if shape.is_empty() || shape.contains(&0) || shape.iter().product::<usize>() != numel {
        return Err(Error::shape(
            "reshape",
            format!("a shape of {numel} elements with no zero dimension"),
            format!("{shape:?}"),
        ));
    }
    Ok(shape.to_vec())
}
