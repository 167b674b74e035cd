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
    x: &HostTensor,
    (out_t, out_v): (usize, usize),
    at: impl Fn(&dyn Fn(usize, usize) -> f64, usize, usize) -> f64,
) -> HostTensor {
    let s = x.shape();
    let (t, v) = (s[2], s[3]);
    HostTensor::from_fn([s[0], s[1], out_t, out_v], |idx| {
        let (ov, ot, plane) = (idx % out_v, (idx / out_v) % out_t, idx / (out_v * out_t));
        let read = |tt: usize, vv: usize| x.data()[(plane * t + tt) * v + vv] as f64;
        at(&read, ot, ov) as f32
    })
}

/// Bilinear resize over (T, V) with align_corners=True. x: (N, C, T, V) -> (N, C, To, Vo).
pub fn resize_bilinear(x: &HostTensor, out_t: usize, out_v: usize) -> HostTensor {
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

/// Nearest resize over (T, V) (PyTorch's default mode): source `floor(dst * in / out)`.
pub fn resize_nearest(x: &HostTensor, out_t: usize, out_v: usize) -> HostTensor {
    let (t, v) = (x.shape()[2], x.shape()[3]);
    resample(x, (out_t, out_v), |at, ot, ov| {
        at((ot * t / out_t).min(t - 1), (ov * v / out_v).min(v - 1))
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
}
