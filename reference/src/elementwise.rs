//! Elementwise ops: activations and sums.

use crate::HostTensor;

fn map(x: &HostTensor<f64>, f: impl Fn(f64) -> f64) -> HostTensor<f64> {
    HostTensor::from_fn(x.shape().to_vec(), |i| f(x.data()[i]))
}

pub fn relu(x: &HostTensor<f64>) -> HostTensor<f64> {
    map(x, |v| v.max(0.0))
}

pub fn sigmoid(x: &HostTensor<f64>) -> HostTensor<f64> {
    map(x, |v| 1.0 / (1.0 + (-v).exp()))
}

pub fn tanh(x: &HostTensor<f64>) -> HostTensor<f64> {
    map(x, f64::tanh)
}

/// `a + b`, same shapes.
pub fn add(a: &HostTensor<f64>, b: &HostTensor<f64>) -> HostTensor<f64> {
    assert_eq!(a.shape(), b.shape(), "add: shapes differ");
    HostTensor::from_fn(a.shape().to_vec(), |i| a.data()[i] + b.data()[i])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::concat_channels;

    #[test]
    fn activations_by_hand() {
        let x = HostTensor::new([3], vec![-1.0, 0.0, 2.0]);
        assert_eq!(relu(&x).data(), &[0.0, 0.0, 2.0]);
        let s = sigmoid(&x);
        assert!((s.data()[0] - 0.268_941_42).abs() < 1e-7 && s.data()[1] == 0.5);
        let t = tanh(&x);
        assert!((t.data()[2] - 0.964_027_6).abs() < 1e-7);
        assert_eq!(add(&x, &x).data(), &[-2.0, 0.0, 4.0]);
    }

    #[test]
    fn concat_interleaves_per_batch() {
        let a = HostTensor::new([2, 1, 2], vec![1.0, 2.0, 3.0, 4.0]);
        let b = HostTensor::new([2, 2, 2], vec![5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]);
        let y = concat_channels(&[&a, &b]);
        assert_eq!(y.shape(), &[2, 3, 2]);
        assert_eq!(
            y.data(),
            &[
                1.0, 2.0, 5.0, 6.0, 7.0, 8.0, 3.0, 4.0, 9.0, 10.0, 11.0, 12.0
            ]
        );
    }
}
