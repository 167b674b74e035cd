//! Layout ops: channel concatenation and channel windows.

use crate::HostTensor;

/// Concatenation along axis 1: every input is (N, C_i, ...rest) with the same N and rest.
pub fn concat_channels(xs: &[&HostTensor<f64>]) -> HostTensor<f64> {
    assert!(!xs.is_empty(), "concat_channels: no inputs");
    let first = xs[0].shape();
    let n = first[0];
    let rest = &first[2..];
    let inner: usize = rest.iter().product();
    for x in xs {
        assert!(
            x.shape()[0] == n && &x.shape()[2..] == rest,
            "concat_channels: {:?} vs {:?}",
            x.shape(),
            first
        );
    }
    let c_total: usize = xs.iter().map(|x| x.shape()[1]).sum();
    let mut shape = vec![n, c_total];
    shape.extend_from_slice(rest);
    let mut data = Vec::with_capacity(n * c_total * inner);
    for b in 0..n {
        for x in xs {
            let block = x.shape()[1] * inner;
            data.extend_from_slice(&x.data()[b * block..(b + 1) * block]);
        }
    }
    HostTensor::new(shape, data)
}

/// Channels `start .. start + len` of x (N, C, ...rest).
pub fn narrow_channels(x: &HostTensor<f64>, start: usize, len: usize) -> HostTensor<f64> {
    let s = x.shape();
    assert!(
        s.len() >= 2 && start + len <= s[1],
        "narrow_channels: {start}+{len} of {s:?}"
    );
    let inner: usize = s[2..].iter().product();
    let mut shape = s.to_vec();
    shape[1] = len;
    HostTensor::from_fn(shape, |idx| {
        let within = idx % (len * inner);
        let nn = idx / (len * inner);
        x.data()[(nn * s[1] + start) * inner + within]
    })
}
