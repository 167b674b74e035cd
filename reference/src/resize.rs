//! Resizes over (T, V) as PyTorch's `F.interpolate` computes them.

use crate::HostTensor;

/// Source coordinate of output index `dst` for bilinear with align_corners=True:
/// `dst * (in - 1) / (out - 1)`, and 0 when out == 1.
pub fn align_corners_source(dst: usize, input: usize, output: usize) -> f64 {
    if output <= 1 {
        0.0
    } else {
        dst as f64 * (input - 1) as f64 / (output - 1) as f64
    }
}

/// x (N, C, T, V) -> (N, C, To, Vo), each output `at(plane, ot, ov)` where `plane(tt, vv)`
/// reads x's (n, c) plane of T x V.
fn resample(
    x: &HostTensor<f64>,
    (out_t, out_v): (usize, usize),
    at: impl Fn(&dyn Fn(usize, usize) -> f64, usize, usize) -> f64,
) -> HostTensor<f64> {
    let s = x.shape();
    let (t, v) = (s[2], s[3]);
    HostTensor::from_fn([s[0], s[1], out_t, out_v], |idx| {
        let (ov, ot, plane) = (idx % out_v, (idx / out_v) % out_t, idx / (out_v * out_t));
        let read = |tt: usize, vv: usize| x.data()[(plane * t + tt) * v + vv];
        at(&read, ot, ov)
    })
}

/// Bilinear resize over (T, V) with align_corners=True. x: (N, C, T, V) -> (N, C, To, Vo).
pub fn resize_bilinear(x: &HostTensor<f64>, out_t: usize, out_v: usize) -> HostTensor<f64> {
    let (t, v) = (x.shape()[2], x.shape()[3]);
    resample(x, (out_t, out_v), |at, ot, ov| {
        let st = align_corners_source(ot, t, out_t);
        let sv = align_corners_source(ov, v, out_v);
        let (t0, v0) = (st.floor() as usize, sv.floor() as usize);
        let (t1, v1) = ((t0 + 1).min(t - 1), (v0 + 1).min(v - 1));
        let (ft, fv) = (st - t0 as f64, sv - v0 as f64);
        let top = at(t0, v0) * (1.0 - fv) + at(t0, v1) * fv;
        let bottom = at(t1, v0) * (1.0 - fv) + at(t1, v1) * fv;
        top * (1.0 - ft) + bottom * ft
    })
}

/// The source index of output `dst` of PyTorch's nearest mode (`nearest_idx`): `dst` when
/// the sizes are equal, `dst / 2` when the output is twice the input, else
/// `floor(dst * (in / out))` with the scale and the product in f32, at most `in - 1`. The f32
/// scale is PyTorch's (its float32 and CUDA kernels; its float64 CPU kernel follows it on
/// short outputs only), and on some sizes it is not `floor(dst * in / out)`: 2 -> 82 takes
/// source 0 for output 41, where the exact quotient is 1.
pub fn nearest_source(dst: usize, input: usize, output: usize) -> usize {
    if output == input {
        dst
    } else if output == 2 * input {
        dst / 2
    } else {
        let scale = input as f32 / output as f32;
        ((dst as f32 * scale).floor() as usize).min(input - 1)
    }
}

/// Nearest resize over (T, V) (PyTorch's default mode), sources by [`nearest_source`].
pub fn resize_nearest(x: &HostTensor<f64>, out_t: usize, out_v: usize) -> HostTensor<f64> {
    let (t, v) = (x.shape()[2], x.shape()[3]);
    resample(x, (out_t, out_v), |at, ot, ov| {
        at(nearest_source(ot, t, out_t), nearest_source(ov, v, out_v))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_align_corners_hits_the_corners() {
        let x = HostTensor::new([1, 1, 2, 1], vec![1.0, 3.0]);
        assert_eq!(resize_bilinear(&x, 3, 1).data(), &[1.0, 2.0, 3.0]);
        // Output size 1 takes index 0.
        assert_eq!(resize_bilinear(&x, 1, 1).data(), &[1.0]);
    }

    #[test]
    fn nearest_floors() {
        let x = HostTensor::new([1, 1, 3, 1], vec![1.0, 2.0, 3.0]);
        // 3 -> 5: floor(i * 3 / 5) = 0 0 1 1 2.
        assert_eq!(resize_nearest(&x, 5, 1).data(), &[1.0, 1.0, 2.0, 2.0, 3.0]);
    }

    #[test]
    fn nearest_sources_are_pytorchs() {
        // PyTorch 2.16's float32 F.interpolate(nearest) on these sizes (and 1..70 -> 1..400).
        assert_eq!(nearest_source(41, 2, 82), 0);
        assert_eq!(nearest_source(37, 6, 74), 2);
        assert_eq!(
            (0..5).map(|d| nearest_source(d, 3, 5)).collect::<Vec<_>>(),
            [0, 0, 1, 1, 2]
        );
        assert_eq!(nearest_source(5, 3, 6), 2);
        assert_eq!(nearest_source(4, 26, 26), 4);
    }
}
