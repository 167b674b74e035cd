//! The image encoder's ops over (N, C, D, H, W), D the sampled frames: 3D convolution as an
//! implicit GEMM, and 3D max pooling.

use mmgcn_reference::Window3d;

use super::Activation;
use crate::error::{Error, Result};

/// A 3D conv's stride and zero padding (D, H, W), and the activation after bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3d {
    pub stride: [usize; 3],
    pub padding: [usize; 3],
    pub act: Activation,
}

impl Default for Conv3d {
    fn default() -> Self {
        Self {
            stride: [1; 3],
            padding: [0; 3],
            act: Activation::None,
        }
    }
}

/// `shape` as `(N, C, D, H, W)`, or an error naming the op and the argument.
pub(crate) fn ncdhw(op: &'static str, what: &str, shape: &[usize]) -> Result<[usize; 5]> {
    match *shape {
        [n, c, d, h, w] if n * c * d * h * w > 0 => Ok([n, c, d, h, w]),
        _ => Err(Error::shape(
            op,
            format!("{what} of shape (N, C, D, H, W) with no zero dimension"),
            format!("{shape:?}"),
        )),
    }
}

/// Output extent of a window over `input`, or an error when the input is smaller than the
/// padded window.
fn window_out(op: &'static str, win: Window3d, input: [usize; 3]) -> Result<[usize; 3]> {
    for a in 0..3 {
        if win.kernel[a] == 0 || win.stride[a] == 0 {
            return Err(Error::param(
                op,
                format!("kernel and stride must be at least 1: {win:?}"),
            ));
        }
        if input[a] + 2 * win.padding[a] < win.kernel[a] {
            return Err(Error::shape(
                op,
                format!(
                    "an input of at least {} along {} for kernel {:?} and padding {:?}",
                    win.kernel[a] - 2 * win.padding[a],
                    ["D", "H", "W"][a],
                    win.kernel,
                    win.padding
                ),
                format!("{input:?} (D, H, W)"),
            ));
        }
    }
    Ok(win.out_dims(input))
}

/// Shape rule of [`Backend::conv3d`](crate::backend::Backend::conv3d): x (N, Cin, D, H, W), w (Cout, Cin, KD, KH, KW), bias (Cout) ->
/// (N, Cout, OD, OH, OW).
pub fn conv3d_shape(
    x: &[usize],
    w: &[usize],
    bias: Option<&[usize]>,
    p: Conv3d,
) -> Result<[usize; 5]> {
    const OP: &str = "conv3d";
    let [n, cin, d, h, wd] = ncdhw(OP, "x", x)?;
    let [cout, wcin, kd, kh, kw] = ncdhw(OP, "w", w)?;
    if wcin != cin {
        return Err(Error::shape(
            OP,
            format!("w with {cin} input channels (Cout, {cin}, KD, KH, KW)"),
            format!("{w:?}"),
        ));
    }
    super::expect_shape(OP, "bias", bias, &[cout])?;
    let win = Window3d {
        kernel: [kd, kh, kw],
        stride: p.stride,
        padding: p.padding,
    };
    let [od, oh, ow] = window_out(OP, win, [d, h, wd])?;
    Ok([n, cout, od, oh, ow])
}

/// Shape rule of [`Backend::max_pool3d`](crate::backend::Backend::max_pool3d): x (N, C, D, H, W) -> (N, C, OD, OH, OW). Padding may be at
/// most half the kernel (PyTorch's rule), so every window holds a cell.
pub fn max_pool3d_shape(x: &[usize], win: Window3d) -> Result<[usize; 5]> {
    const OP: &str = "max_pool3d";
    let [n, c, d, h, w] = ncdhw(OP, "x", x)?;
    if (0..3).any(|a| 2 * win.padding[a] > win.kernel[a]) {
        return Err(Error::param(
            OP,
            format!(
                "padding {:?} must be at most half the kernel {:?}",
                win.padding, win.kernel
            ),
        ));
    }
    let [od, oh, ow] = window_out(OP, win, [d, h, w])?;
    Ok([n, c, od, oh, ow])
}
