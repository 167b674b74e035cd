//! One call of a tunable op: its shapes and parameters, its shape class (what a tuned choice
//! is kept for), and running it on any executor on seeded inputs.

use mmgcn_reference::HostTensor;

use super::super::blocked_tiles as blocked;
use super::super::gemm::Gemm;
use crate::backend::Backend;
use crate::error::Result;
use crate::ops::conv::{Pointwise, Temporal};
use crate::ops::volume::Conv3d;

/// The ops whose kernels have tile choices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TunedOp {
    Pointwise,
    Temporal,
    Conv3d,
}

impl TunedOp {
    pub fn name(self) -> &'static str {
        match self {
            Self::Pointwise => "pointwise_conv",
            Self::Temporal => "temporal_conv",
            Self::Conv3d => "conv3d",
        }
    }

    pub const ALL: [TunedOp; 3] = [Self::Pointwise, Self::Temporal, Self::Conv3d];
}

/// An op's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OpParams {
    Pointwise(Pointwise),
    Temporal(Temporal),
    Conv3d(Conv3d),
}

/// One call: x, w and the output's shapes, its parameters, and whether it adds a residual.
#[derive(Clone, Debug, PartialEq)]
pub struct TunedCall {
    pub op: TunedOp,
    pub x: Vec<usize>,
    pub w: Vec<usize>,
    pub out: Vec<usize>,
    pub params: OpParams,
    pub residual: bool,
}

/// The power of two at or above `n` (1 for 0): the shape classes' buckets.
fn bucket(n: usize) -> usize {
    n.max(1).next_power_of_two()
}

impl TunedCall {
    pub fn new(x: &[usize], w: &[usize], out: &[usize], params: OpParams, residual: bool) -> Self {
        let op = match params {
            OpParams::Pointwise(_) => TunedOp::Pointwise,
            OpParams::Temporal(_) => TunedOp::Temporal,
            OpParams::Conv3d(_) => TunedOp::Conv3d,
        };
        Self {
            op,
            x: x.to_vec(),
            w: w.to_vec(),
            out: out.to_vec(),
            params,
            residual,
        }
    }

    pub fn cout(&self) -> usize {
        self.out[1]
    }

    /// Depth of the GEMM: input channels per group x taps.
    pub fn depth(&self) -> usize {
        self.w[1..].iter().product()
    }

    /// Columns of the output over the batch: N x positions.
    pub fn columns(&self) -> usize {
        self.out[0] * self.out[2..].iter().product::<usize>()
    }

    /// The shape class a tuned choice is kept for: the op, and Cout, depth and columns each
    /// rounded up to a power of two (`pointwise_conv c64 d64 n4096`).
    pub fn class(&self) -> String {
        format!(
            "{} c{} d{} n{}",
            self.op.name(),
            bucket(self.cout()),
            bucket(self.depth()),
            bucket(self.columns())
        )
    }

    /// Whether the vec4 variants keep their vec4s aligned on these shapes (conv3d's decides
    /// per channel range itself).
    pub fn vec4_aligned(&self) -> bool {
        match self.params {
            OpParams::Pointwise(p) => {
                self.x[1].is_multiple_of(4)
                    && (self.x[2] * self.x[3]).is_multiple_of(4)
                    && p.t_stride == 1
            }
            OpParams::Temporal(_) => (self.w[1] * self.w[2]).is_multiple_of(4),
            OpParams::Conv3d(_) => true,
        }
    }

    /// Whether the kernels `gemm` runs for this call have tile choices: not the grouped K x 1
    /// convs that take the shared 4 x 4 kernel.
    pub(crate) fn tunable(&self, gemm: Gemm<'_>) -> bool {
        let OpParams::Temporal(p) = self.params else {
            return true;
        };
        match gemm {
            Gemm::Blocked => {
                p.groups == 1
                    || (self.cout() / p.groups).is_multiple_of(blocked::TEMPORAL_BLOCK.0 as usize)
            }
            Gemm::Tiled | Gemm::Coop(_) => p.groups == 1,
        }
    }

    /// Seeded inputs in [-1, 1) (w scaled by 1/sqrt(depth), so outputs stay near 1): x, w,
    /// bias and, where the call adds one, the residual.
    pub fn inputs(&self, seed: u64) -> Vec<HostTensor> {
        let scale = 1.0 / (self.depth() as f32).sqrt();
        let mut t = vec![
            HostTensor::seeded_uniform(self.x.clone(), seed, 1.0),
            HostTensor::seeded_uniform(self.w.clone(), seed + 1, scale),
            HostTensor::seeded_uniform([self.cout()], seed + 2, 0.1),
        ];
        if self.residual {
            t.push(HostTensor::seeded_uniform(self.out.clone(), seed + 3, 1.0));
        }
        t
    }

    /// The batch entries a measurement checks against the reference: the first and the last
    /// (a kernel's per-sample offsets are wrong at one end if anywhere), which keeps the f64
    /// reference's cost that of two samples at any N.
    pub fn checked_samples(&self) -> Vec<usize> {
        match self.x[0] {
            0 | 1 => vec![0],
            n => vec![0, n - 1],
        }
    }

    /// This call on `samples` of `inputs` only (x and the residual narrowed; w and the bias
    /// whole): what the reference computes for [`TunedCall::checked_samples`].
    pub fn narrowed(&self, inputs: &[HostTensor], samples: &[usize]) -> (Self, Vec<HostTensor>) {
        let mut call = self.clone();
        call.x[0] = samples.len();
        call.out[0] = samples.len();
        let narrowed = inputs
            .iter()
            .enumerate()
            .map(|(i, t)| match i {
                0 | 3 => batch_entries(t, samples),
                _ => t.clone(),
            })
            .collect();
        (call, narrowed)
    }

    /// Runs the call on `b` over `inputs` (uploaded), as the model runs it.
    pub fn run<B: Backend>(&self, b: &B, inputs: &[B::Tensor]) -> Result<B::Tensor> {
        let (x, w, bias, residual) = (&inputs[0], &inputs[1], Some(&inputs[2]), inputs.get(3));
        match self.params {
            OpParams::Pointwise(p) => b.pointwise_conv(x, w, bias, residual, p),
            OpParams::Temporal(p) => b.temporal_conv(x, w, bias, residual, p),
            OpParams::Conv3d(p) => b.conv3d(x, w, bias, p),
        }
    }

    /// `inputs` uploaded to `b`.
    pub fn upload<B: Backend>(&self, b: &B, inputs: &[HostTensor]) -> Result<Vec<B::Tensor>> {
        inputs.iter().map(|t| b.upload(t)).collect()
    }
}

/// The entries `samples` of `t`'s first axis.
pub fn batch_entries<E: Clone + mmgcn_reference::Element>(
    t: &HostTensor<E>,
    samples: &[usize],
) -> HostTensor<E> {
    let per = t.data().len() / t.shape()[0].max(1);
    let data = samples
        .iter()
        .flat_map(|&s| t.data()[s * per..(s + 1) * per].iter().cloned())
        .collect();
    let mut shape = t.shape().to_vec();
    shape[0] = samples.len();
    HostTensor::new(shape, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_bucket_by_powers_of_two() {
        let p = OpParams::Pointwise(Pointwise::default());
        let a = TunedCall::new(&[1, 64, 120, 26], &[96, 64], &[1, 96, 120, 26], p, false);
        assert_eq!(a.class(), "pointwise_conv c128 d64 n4096");
        let b = TunedCall::new(&[2, 64, 60, 26], &[128, 64], &[2, 128, 60, 26], p, true);
        assert_eq!(a.class(), b.class());
    }

    #[test]
    fn the_check_takes_the_first_and_last_samples() {
        let p = OpParams::Pointwise(Pointwise::default());
        let c = TunedCall::new(&[3, 2, 1, 2], &[4, 2], &[3, 4, 1, 2], p, true);
        assert_eq!(c.checked_samples(), vec![0, 2]);
        let inputs = c.inputs(1);
        let (narrow, narrowed) = c.narrowed(&inputs, &[0, 2]);
        assert_eq!((narrow.x[0], narrow.out[0]), (2, 2));
        assert_eq!(narrowed[0].shape(), &[2, 2, 1, 2]);
        assert_eq!(&narrowed[0].data()[..4], &inputs[0].data()[..4]);
        assert_eq!(&narrowed[0].data()[4..], &inputs[0].data()[8..]);
        assert_eq!(narrowed[1], inputs[1]);
        assert_eq!(narrowed[3].shape(), &[2, 4, 1, 2]);
    }
}
