//! The spatial half of an encoder unit: graph convolution over the V nodes with an adjacency
//! that is partly fixed, partly learned and partly computed from the input.
//!
//! - [`AttentionGcn`] is PGCN's `unit_gcn`: per subset an attention matrix over the whole
//!   sequence, sigmoid, plus A + PA; aggregation; one 1x1 conv over the stacked subsets.
//! - [`CtrGcn`] is TFGCN's `unit_gcn` of three `CTRGC`s: channel-wise topologies from the time
//!   means of two projections, expanded to every output channel, plus PA.

use mmgcn_reference::HostTensor;

use super::layers::{Conv, HostConv, Residual, bn_affine, conv_dims, pointwise_spec};
use crate::backend::Backend;
use crate::error::Result;
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::{Pointwise, Temporal};

/// `(Cout, Cin)` of the conv `name` (its 1x1 shape is checked when it is read).
fn widths(r: &mut WeightReader, name: &str) -> Option<(usize, usize)> {
    let [cout, cin, ..] = conv_dims(r, name)?;
    Some((cout, cin))
}

/// The residual of `unit_gcn`: identity when the widths agree, else a 1x1 conv with bias and
/// BatchNorm under `conv` / `bn`.
fn gcn_residual<B: Backend>(
    r: &mut WeightReader,
    b: &B,
    (conv, bn): (&str, &str),
    cin: usize,
    cout: usize,
) -> Result<Residual<B>> {
    if cin == cout {
        return Ok(Residual::Identity);
    }
    let host = pointwise_spec(conv, true, Some(bn), cout, cin).read(r);
    Ok(Residual::Conv(Conv::pointwise(
        b,
        &host,
        Pointwise::default(),
    )?))
}

/// PGCN's graph convolution.
#[derive(Clone, Debug)]
pub struct AttentionGcn<B: Backend> {
    /// conv_a of every subset then conv_b: (2*S*Ce, Cin).
    proj: Conv<B>,
    /// conv_c's scalars: (S).
    coef: B::Tensor,
    /// The fixed adjacency plus PA: (S, V, V).
    adj: B::Tensor,
    /// conv_d of every subset side by side over the stacked aggregations, `bn` folded:
    /// (Cout, S*Cin), with the residual and ReLU fused.
    mix: Conv<B>,
    down: Residual<B>,
    pub cin: usize,
    pub cout: usize,
}

impl<B: Backend> AttentionGcn<B> {
    /// Loads `{prefix}.conv_a.i`, `conv_b.i`, `conv_c.i`, `conv_d.i`, `PA`, `bn`, `down.*`;
    /// `graph` is the fixed (S, V, V) adjacency. `None` when a width-giving name is missing.
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        prefix: &str,
        graph: &HostTensor,
    ) -> Result<Option<Self>> {
        let (s, v) = (graph.shape()[0], graph.shape()[1]);
        let (Some((cout, cin)), Some((ce, _))) = (
            widths(r, &format!("{prefix}.conv_d.0")),
            widths(r, &format!("{prefix}.conv_a.0")),
        ) else {
            r.skip_prefix(prefix);
            return Ok(None);
        };
        let read = |r: &mut WeightReader, part: &str, i: usize, cout: usize| {
            pointwise_spec(&format!("{prefix}.{part}.{i}"), true, None, cout, cin).read(r)
        };
        let mut parts: Vec<HostConv> = (0..s).map(|i| read(r, "conv_a", i, ce)).collect();
        parts.extend((0..s).map(|i| read(r, "conv_b", i, ce)));
        let proj = HostConv::stack(&parts);
        let coef: Vec<f64> = (0..s)
            .map(|i| {
                r.tensor(&format!("{prefix}.conv_c.{i}.weight"), &[1, 1, 1])
                    .data()[0]
            })
            .collect();
        let pa = r.tensor(&format!("{prefix}.PA"), &[s, v, v]);
        // The fixed adjacency is f32 in the authors' code too (`A.astype(np.float32)`),
        // promoted when PA is added.
        let adj = HostTensor::from_fn([s, v, v], |i| graph.data()[i] as f64 + pa.data()[i]);

        // conv_d over the stacked aggregations: column i*Cin + c is conv_d.i's input c.
        let d: Vec<HostConv> = (0..s).map(|i| read(r, "conv_d", i, cout)).collect();
        let w = HostTensor::from_fn([cout, s * cin, 1], |idx| {
            let (o, col) = (idx / (s * cin), idx % (s * cin));
            d[col / cin].w.data()[o * cin + col % cin]
        });
        let bias = HostTensor::from_fn([cout], |o| {
            d.iter()
                .map(|c| c.bias.as_ref().map_or(0.0, |b| b.data()[o]))
                .sum::<f64>()
        });
        let mix = HostConv {
            w,
            bias: Some(bias),
        }
        .fold_bn(r, &format!("{prefix}.bn"));
        let relu = Pointwise {
            act: Activation::Relu,
            ..Default::default()
        };
        Ok(Some(Self {
            proj: Conv::pointwise(b, &proj, Pointwise::default())?,
            coef: b.upload(&HostTensor::new([s], coef))?,
            adj: b.upload(&adj)?,
            mix: Conv::pointwise(b, &mix, relu)?,
            down: gcn_residual(
                r,
                b,
                (&format!("{prefix}.down.0"), &format!("{prefix}.down.1")),
                cin,
                cout,
            )?,
            cin,
            cout,
        }))
    }

    /// x (N, Cin, T, V) -> (N, Cout, T, V).
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let proj = self.proj.forward(b, x, None)?;
        let adjacency = b.pgcn_attention(&proj, &self.coef, &self.adj)?;
        let aggregated = b.graph_aggregate(x, &adjacency)?;
        let down = self.down.forward(b, x)?;
        self.mix.forward(b, &aggregated, down.as_ref())
    }
}

/// TFGCN's graph convolution (three CTR-GCs summed, BatchNorm, residual, ReLU).
#[derive(Clone, Debug)]
pub struct CtrGcn<B: Backend> {
    /// conv1 of every subset then conv2, applied to the time mean: (2*S*R, Cin).
    relation: Conv<B>,
    /// conv4 of every subset times alpha, grouped by subset: (S*Cout, R, 1).
    expand: Conv<B>,
    /// conv3 of every subset with the BatchNorm scale folded in: (S*Cout, Cin).
    value: Conv<B>,
    pa: B::Tensor,
    /// The BatchNorm shift: (Cout).
    shift: B::Tensor,
    residual: Residual<B>,
    subsets: usize,
    pub cin: usize,
    pub cout: usize,
}

impl<B: Backend> CtrGcn<B> {
    /// Loads `{prefix}.convs.k.conv1..4`, `alpha`, `PA`, `bn`, `residual.conv.*`; the graph
    /// gives the subset and node counts (its matrices only initialised PA in training).
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        prefix: &str,
        graph: &HostTensor,
    ) -> Result<Option<Self>> {
        let (s, v) = (graph.shape()[0], graph.shape()[1]);
        let (Some((cout, cin)), Some((rel, _))) = (
            widths(r, &format!("{prefix}.convs.0.conv3")),
            widths(r, &format!("{prefix}.convs.0.conv1")),
        ) else {
            r.skip_prefix(prefix);
            return Ok(None);
        };
        let conv = |r: &mut WeightReader, k: usize, n: usize, cout: usize, cin: usize| {
            pointwise_spec(
                &format!("{prefix}.convs.{k}.conv{n}"),
                true,
                None,
                cout,
                cin,
            )
            .read(r)
        };
        let mut parts: Vec<HostConv> = (0..s).map(|k| conv(r, k, 1, rel, cin)).collect();
        parts.extend((0..s).map(|k| conv(r, k, 2, rel, cin)));
        let relation = HostConv::stack(&parts);

        let alpha = r.tensor(&format!("{prefix}.alpha"), &[s]);
        let expand: Vec<HostConv> = (0..s)
            .map(|k| conv(r, k, 4, cout, rel).scaled(&vec![alpha.data()[k]; cout]))
            .collect();
        let expand = HostConv::stack(&expand);

        let (scale, shift) = bn_affine(r, &format!("{prefix}.bn"), cout);
        let value: Vec<HostConv> = (0..s)
            .map(|k| conv(r, k, 3, cout, cin).scaled(&scale))
            .collect();
        let value = HostConv::stack(&value);
        let pa = r.tensor(&format!("{prefix}.PA"), &[s, v, v]);
        Ok(Some(Self {
            relation: Conv::pointwise(b, &relation, Pointwise::default())?,
            expand: Conv::temporal(
                b,
                &expand,
                Temporal {
                    groups: s,
                    ..Default::default()
                },
            )?,
            value: Conv::pointwise(b, &value, Pointwise::default())?,
            // f32 whatever the executor stores, as every weight (`ops::weight_f32`).
            pa: b.upload_f32(&pa)?,
            shift: b.upload_f32(&HostTensor::new([cout], shift))?,
            residual: gcn_residual(
                r,
                b,
                (
                    &format!("{prefix}.residual.conv.0"),
                    &format!("{prefix}.residual.conv.1"),
                ),
                cin,
                cout,
            )?,
            subsets: s,
            cin,
            cout,
        }))
    }

    /// x (N, Cin, T, V) -> (N, Cout, T, V).
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let v = b.shape(x)[3];
        // conv1/conv2 then the mean over T equals the mean over T then conv1/conv2. The
        // relations, differences of time means, are one adjacency for every frame, in f32
        // whatever the executor stores: an f16 rounding there is one error shared by all T
        // frames, which the decoder's temporal pooling then keeps instead of averaging out.
        let mean = b.adaptive_avg_pool(&b.to_f32(x)?, 1, v)?;
        let proj = self.relation.forward(b, &mean, None)?;
        let relations = b.ctr_relation(&proj, self.subsets)?;
        let adjacency = self.expand.forward(b, &relations, None)?;
        let values = self.value.forward(b, x, None)?;
        let residual = self.residual.forward(b, x)?;
        b.ctr_aggregate(
            &values,
            &adjacency,
            &self.pa,
            &self.shift,
            residual.as_ref(),
            Activation::Relu,
        )
    }
}

/// Either kind, as an encoder unit holds it.
#[derive(Clone, Debug)]
pub enum GraphConv<B: Backend> {
    Attention(AttentionGcn<B>),
    Ctr(CtrGcn<B>),
}

impl<B: Backend> GraphConv<B> {
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        match self {
            Self::Attention(g) => g.forward(b, x),
            Self::Ctr(g) => g.forward(b, x),
        }
    }

    pub fn widths(&self) -> (usize, usize) {
        match self {
            Self::Attention(g) => (g.cin, g.cout),
            Self::Ctr(g) => (g.cin, g.cout),
        }
    }
}
