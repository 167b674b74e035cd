//! Eval-mode batch normalisation (running statistics) and a per-channel affine.

use crate::HostTensor;

/// BatchNorm parameters as PyTorch stores them: weight (gamma), bias (beta), running mean and
/// running variance, each of length C, and eps.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    pub weight: Vec<f64>,
    pub bias: Vec<f64>,
    pub running_mean: Vec<f64>,
    pub running_var: Vec<f64>,
    pub eps: f64,
}

impl BatchNorm {
    pub fn channels(&self) -> usize {
        self.weight.len()
    }

    /// `(x - mean) / sqrt(var + eps) * weight + bias` for channel `c`, in f64.
    pub fn apply(&self, c: usize, x: f64) -> f64 {
        (x - self.running_mean[c]) / (self.running_var[c] + self.eps).sqrt() * self.weight[c]
            + self.bias[c]
    }
}

/// BatchNorm over axis 1 of x: (N, C, ...).
pub fn batch_norm(x: &HostTensor<f64>, bn: &BatchNorm) -> HostTensor<f64> {
    assert!(
        x.rank() >= 2 && x.shape()[1] == bn.channels(),
        "batch_norm: x {:?} vs {} channels",
        x.shape(),
        bn.channels()
    );
    let c = x.shape()[1];
    let inner: usize = x.shape()[2..].iter().product();
    HostTensor::from_fn(x.shape().to_vec(), |i| {
        bn.apply((i / inner) % c, x.data()[i])
    })
}

/// The models' `data_bn`: motion (N, C, T, V, M) is viewed as (N, M*V*C, T), normalised by a
/// BatchNorm1d of M*V*C channels (channel index m*V*C + v*C + c), and returned as
/// (N*M, C, T, V), the layout the encoders take.
pub fn data_batch_norm(motion: &HostTensor<f64>, bn: &BatchNorm) -> HostTensor<f64> {
    let &[n, c, t, v, m] = motion.shape() else {
        panic!(
            "data_batch_norm: motion must be (N, C, T, V, M), got {:?}",
            motion.shape()
        )
    };
    assert_eq!(
        bn.channels(),
        m * v * c,
        "data_batch_norm: BatchNorm1d size"
    );
    let mut y = HostTensor::zeros([n * m, c, t, v]);
    for b in 0..n {
        for p in 0..m {
            for ci in 0..c {
                for ti in 0..t {
                    for vi in 0..v {
                        let x = motion.at(&[b, ci, ti, vi, p]);
                        let ch = p * v * c + vi * c + ci;
                        let off = y.offset(&[b * m + p, ci, ti, vi]);
                        y.data_mut()[off] = bn.apply(ch, x);
                    }
                }
            }
        }
    }
    y
}

/// `y[n, c, t, v] = (x[n, c, t, v] - centre[c, v]) * scale[c, v] + shift[c, v]` where centre
/// (zero when absent), scale and shift are (C, V), or (C) and broadcast over V.
/// x: (N, C, T, V).
pub fn channel_affine(
    x: &HostTensor<f64>,
    centre: Option<&HostTensor<f64>>,
    scale: &HostTensor<f64>,
    shift: &HostTensor<f64>,
) -> HostTensor<f64> {
    let &[_, c, _, v] = x.shape() else {
        panic!(
            "channel_affine: x must be (N, C, T, V), got {:?}",
            x.shape()
        )
    };
    assert_eq!(
        scale.shape(),
        shift.shape(),
        "channel_affine: scale and shift shapes"
    );
    if let Some(m) = centre {
        assert_eq!(m.shape(), scale.shape(), "channel_affine: centre shape");
    }
    let per_node = match scale.shape() {
        [sc] if *sc == c => false,
        [sc, sv] if *sc == c && *sv == v => true,
        s => panic!("channel_affine: scale {s:?} for x {:?}", x.shape()),
    };
    let t = x.shape()[2];
    HostTensor::from_fn(x.shape().to_vec(), |i| {
        let vi = i % v;
        let ci = (i / (v * t)) % c;
        let p = if per_node { ci * v + vi } else { ci };
        let m = centre.map_or(0.0, |m| m.data()[p]);
        (x.data()[i] - m) * scale.data()[p] + shift.data()[p]
    })
}

/// LayerNorm over everything but the batch axis, weight 1 and bias 0 (MMGCN creates it
/// inside forward): `y = (x - mean) / sqrt(var + eps)`, biased variance, per sample.
pub fn layer_norm(x: &HostTensor<f64>, eps: f64) -> HostTensor<f64> {
    let n = x.shape()[0];
    let per = x.numel() / n.max(1);
    let mut y = x.clone();
    for chunk in y.data_mut().chunks_mut(per.max(1)).take(n) {
        let mean = chunk.iter().sum::<f64>() / per as f64;
        let var = chunk.iter().map(|&v| (v - mean).powi(2)).sum::<f64>() / per as f64;
        let inv = 1.0 / (var + eps).sqrt();
        for v in chunk.iter_mut() {
            *v = (*v - mean) * inv;
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bn2() -> BatchNorm {
        BatchNorm {
            weight: vec![2.0, 1.0],
            bias: vec![1.0, -1.0],
            running_mean: vec![1.0, 0.0],
            running_var: vec![3.0, 0.0],
            eps: 1.0,
        }
    }

    #[test]
    fn batch_norm_by_hand() {
        let x = HostTensor::new([1, 2, 2], vec![1.0, 3.0, 4.0, -2.0]);
        let y = batch_norm(&x, &bn2());
        // c0: (x-1)/2*2+1 -> 1, 3 ; c1: x/1 - 1 -> 3, -3
        assert_eq!(y.data(), &[1.0, 3.0, 3.0, -3.0]);
    }

    #[test]
    fn data_bn_indexes_channels_as_v_times_c_plus_c() {
        // N=1, C=2, T=1, V=2, M=1: BN channel of (c, v) is v*2 + c.
        let motion = HostTensor::new([1, 2, 1, 2, 1], vec![10.0, 20.0, 30.0, 40.0]); // (c, v): (0,0)=10 (0,1)=20 (1,0)=30 (1,1)=40
        let bn = BatchNorm {
            weight: vec![1.0; 4],
            bias: vec![0.0, 1.0, 2.0, 3.0],
            running_mean: vec![0.0; 4],
            running_var: vec![1.0; 4],
            eps: 0.0,
        };
        let y = data_batch_norm(&motion, &bn);
        assert_eq!(y.shape(), &[1, 2, 1, 2]);
        // (c0,v0)->ch0 +0; (c0,v1)->ch2 +2; (c1,v0)->ch1 +1; (c1,v1)->ch3 +3
        assert_eq!(y.data(), &[10.0, 22.0, 31.0, 43.0]);
    }

    #[test]
    fn affine_per_channel_and_per_node() {
        let x = HostTensor::new([1, 2, 1, 2], vec![1.0, 2.0, 3.0, 4.0]);
        let s = HostTensor::new([2], vec![2.0, 3.0]);
        let b = HostTensor::new([2], vec![0.0, 1.0]);
        assert_eq!(
            channel_affine(&x, None, &s, &b).data(),
            &[2.0, 4.0, 10.0, 13.0]
        );
        let s = HostTensor::new([2, 2], vec![1.0, 2.0, 3.0, 4.0]);
        let b = HostTensor::new([2, 2], vec![0.0; 4]);
        assert_eq!(
            channel_affine(&x, None, &s, &b).data(),
            &[1.0, 4.0, 9.0, 16.0]
        );
        let m = HostTensor::new([2, 2], vec![1.0, 1.0, 1.0, 1.0]);
        assert_eq!(
            channel_affine(&x, Some(&m), &s, &b).data(),
            &[0.0, 2.0, 6.0, 12.0]
        );
    }
}
