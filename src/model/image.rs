//! MMGCN's image encoder (`I3D_small` of `model/I3D.py`): a small Inception-style 3D CNN over
//! the sampled camera frames, trained with the model. BatchNorm3d on the frames, conv 3x7x7
//! stride (1,3,3), pool, 1x1, conv 3x7x7 stride (1,3,3), pool, Inception 3a-3b, pool, 4a-4e,
//! pool, 5a-5b, then a 1x1x1 conv to the output width (bias, BN, ReLU).

use mmgcn_reference::{HostTensor, Window3d};

use super::Taps;
use super::layers::{Conv, HostConv, some};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::safetensors::WeightReader;
use crate::ops::Activation;
use crate::ops::conv::Pointwise;
use crate::ops::volume::Conv3d;

/// The encoder's (1 x 3 x 3) stride (1, 2, 2) max pooling between stages.
const STAGE_POOL: Window3d = Window3d {
    kernel: [1, 3, 3],
    stride: [1, 2, 2],
    padding: [0, 1, 1],
};
/// The Inception pool branch's 3 x 3 x 3 stride 1 pooling.
const BRANCH_POOL: Window3d = Window3d {
    kernel: [3, 3, 3],
    stride: [1, 1, 1],
    padding: [1, 1, 1],
};

/// `Unit3D`: conv3d (bias only where stored), BatchNorm3d folded in, ReLU. A 1 x 1 x 1 conv
/// runs as the pointwise kernel over (D, H*W).
#[derive(Clone, Debug)]
pub struct Unit3d<B: Backend> {
    conv: Conv<B>,
    pointwise: bool,
    window: Window3d,
}

impl<B: Backend> Unit3d<B> {
    /// `{p}.conv3d.weight` (Cout, Cin, KD, KH, KW), `{p}.conv3d.bias` when `bias`,
    /// `{p}.batch_norm.*`; zero padding of half the kernel, as every Unit3D of I3D_small has.
    pub fn load(
        r: &mut WeightReader,
        b: &B,
        p: &str,
        bias: bool,
        stride: [usize; 3],
    ) -> Result<Option<Self>> {
        let name = format!("{p}.conv3d.weight");
        // Without the weight the unit's widths are unknown: its other names are set aside so
        // that the one missing name is the one problem reported.
        let Some(shape) = r.shape(&name, "a Conv3d weight (Cout, Cin, KD, KH, KW)") else {
            r.skip_prefix(p);
            return Ok(None);
        };
        let Ok([cout, cin, kd, kh, kw]) = <[usize; 5]>::try_from(shape.as_slice()) else {
            r.invalid(
                &name,
                format!("expected a Conv3d weight (Cout, Cin, KD, KH, KW), found shape {shape:?}"),
            );
            r.skip_prefix(p);
            return Ok(None);
        };
        let w = r.tensor(&name, &[cout, cin, kd, kh, kw]);
        let bias = bias.then(|| r.tensor(&format!("{p}.conv3d.bias"), &[cout]));
        let host = HostConv { w, bias }.fold_bn(r, &format!("{p}.batch_norm"));
        let pointwise = [kd, kh, kw] == [1, 1, 1] && stride == [1, 1, 1];
        let window = Window3d {
            kernel: [kd, kh, kw],
            stride,
            padding: [(kd - 1) / 2, (kh - 1) / 2, (kw - 1) / 2],
        };
        let conv = if pointwise {
            let host = HostConv {
                w: host.w.reshape([cout, cin, 1]).expect("same size"),
                bias: host.bias,
            };
            Conv::pointwise(
                b,
                &host,
                Pointwise {
                    act: Activation::Relu,
                    ..Default::default()
                },
            )?
        } else {
            let p = Conv3d {
                stride,
                padding: window.padding,
                act: Activation::Relu,
            };
            Conv::volume(b, &host, p)?
        };
        Ok(Some(Self {
            conv,
            pointwise,
            window,
        }))
    }

    /// Output (C, D, H, W) of one window for an input extent (D, H, W).
    fn out_dims(&self, dhw: [usize; 3]) -> [usize; 4] {
        let [d, h, w] = self.window.out_dims(dhw);
        [self.conv.widths().1, d, h, w]
    }

    pub fn widths(&self) -> (usize, usize) {
        self.conv.widths()
    }

    /// x (N, Cin, D, H, W) -> (N, Cout, OD, OH, OW).
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        if !self.pointwise {
            return self.conv.forward(b, x, None);
        }
        let s = b.shape(x).to_vec();
        let &[n, c, d, h, w] = s.as_slice() else {
            return Err(Error::shape(
                "image encoder",
                "frames of shape (N, C, D, H, W)",
                format!("{s:?}"),
            ));
        };
        let y = self
            .conv
            .forward(b, &b.reshape(x, &[n, c, d, h * w])?, None)?;
        b.reshape(&y, &[n, self.conv.widths().1, d, h, w])
    }
}

/// `InceptionBlock3D`: 1x1; 1x1 -> 3x3x3; 1x1 -> 5x5x5; 3x3x3 max pool -> 1x1; concatenated.
#[derive(Clone, Debug)]
pub struct Inception<B: Backend> {
    pub name: String,
    branch1: Unit3d<B>,
    branch2: (Unit3d<B>, Unit3d<B>),
    branch3: (Unit3d<B>, Unit3d<B>),
    branch4: Unit3d<B>,
}

impl<B: Backend> Inception<B> {
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let one = [1, 1, 1];
        let unit =
            |r: &mut WeightReader, q: &str| Unit3d::load(r, b, &format!("{p}.{q}"), false, one);
        let branch1 = unit(r, "branch1")?;
        let b2 = (unit(r, "branch2.0")?, unit(r, "branch2.1")?);
        let b3 = (unit(r, "branch3.0")?, unit(r, "branch3.1")?);
        let branch4 = unit(r, "branch4.1")?;
        Ok(Some(Self {
            name: p.to_string(),
            branch1: some!(branch1),
            branch2: (some!(b2.0), some!(b2.1)),
            branch3: (some!(b3.0), some!(b3.1)),
            branch4: some!(branch4),
        }))
    }

    /// Output channels (the four branches').
    fn out_channels(&self) -> usize {
        [
            &self.branch1,
            &self.branch2.1,
            &self.branch3.1,
            &self.branch4,
        ]
        .iter()
        .map(|u| u.widths().1)
        .sum()
    }

    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let y1 = self.branch1.forward(b, x)?;
        let y2 = self.branch2.1.forward(b, &self.branch2.0.forward(b, x)?)?;
        let y3 = self.branch3.1.forward(b, &self.branch3.0.forward(b, x)?)?;
        let y4 = self.branch4.forward(b, &b.max_pool3d(x, BRANCH_POOL)?)?;
        b.concat_channels(&[&y1, &y2, &y3, &y4])
    }
}

/// One step of the encoder, in order.
// Twenty of these per model, built once: boxing the Inception variant buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Stage<B: Backend> {
    Unit(String, Unit3d<B>),
    Pool(String),
    Inception(Inception<B>),
}

/// `I3D_small`: frames (N, 3, D, H, W) in [0, 1] -> features (N, Cout, D, H', W').
#[derive(Clone, Debug)]
pub struct ImageEncoder<B: Backend> {
    name: String,
    /// BatchNorm3d of the frames: (centre, scale, shift), each (3).
    bn3d: [B::Tensor; 3],
    stages: Vec<Stage<B>>,
    pub out_channels: usize,
}

impl<B: Backend> ImageEncoder<B> {
    /// Loads `{p}.bn3d`, `{p}.conv1` .. `{p}.conv_out` (the authors' names).
    pub fn load(r: &mut WeightReader, b: &B, p: &str) -> Result<Option<Self>> {
        let [centre, scale, shift] = super::layers::bn_centred(r, &format!("{p}.bn3d"), 3);
        let strided = [1, 3, 3];
        let mut stages = Vec::new();
        let mut complete = true;
        let unit = |r: &mut WeightReader, name: &str, bias: bool, stride: [usize; 3]| {
            let q = format!("{p}.{name}");
            Unit3d::load(r, b, &q, bias, stride).map(|u| u.map(|u| Stage::Unit(q, u)))
        };
        let mut push = |s: Option<Stage<B>>| match s {
            Some(s) => stages.push(s),
            None => complete = false,
        };
        push(unit(r, "conv1", false, strided)?);
        push(Some(Stage::Pool(format!("{p}.pool1"))));
        push(unit(r, "conv2", false, [1, 1, 1])?);
        push(unit(r, "conv3", false, strided)?);
        push(Some(Stage::Pool(format!("{p}.pool2"))));
        for (block, pool) in [
            ("inception3a", None),
            ("inception3b", Some("pool3")),
            ("inception4a", None),
            ("inception4b", None),
            ("inception4c", None),
            ("inception4d", None),
            ("inception4e", Some("pool4")),
            ("inception5a", None),
            ("inception5b", None),
        ] {
            push(Inception::load(r, b, &format!("{p}.{block}"))?.map(Stage::Inception));
            if let Some(pool) = pool {
                push(Some(Stage::Pool(format!("{p}.{pool}"))));
            }
        }
        let out = unit(r, "conv_out", true, [1, 1, 1])?;
        let out_channels = match &out {
            Some(Stage::Unit(_, u)) => u.widths().1,
            _ => 0,
        };
        push(out);
        if !complete {
            return Ok(None);
        }
        Ok(Some(Self {
            name: p.to_string(),
            // f32 whatever the executor stores, as every weight: a rounded scale would be one
            // coherent error on every pixel of its colour.
            bn3d: [
                b.upload_f32(&HostTensor::new([3], centre))?,
                b.upload_f32(&HostTensor::new([3], scale))?,
                b.upload_f32(&HostTensor::new([3], shift))?,
            ],
            stages,
            out_channels,
        }))
    }

    /// The largest tensor one window of frames (D, H, W) makes on the way through, in
    /// elements, with the stage that makes it; and the output extent (C, D, H', W').
    pub fn peak(&self, dhw: [usize; 3]) -> Result<(usize, String, [usize; 4])> {
        let [d, h, w] = dhw;
        let mut cur = [3, d, h, w];
        let mut peak = (cur.iter().product::<usize>(), "the frames".to_string());
        for stage in &self.stages {
            let (next, name) = match stage {
                Stage::Unit(name, u) => (u.out_dims([cur[1], cur[2], cur[3]]), name),
                Stage::Pool(name) => {
                    let [d, h, w] = STAGE_POOL.out_dims([cur[1], cur[2], cur[3]]);
                    ([cur[0], d, h, w], name)
                }
                Stage::Inception(block) => {
                    ([block.out_channels(), cur[1], cur[2], cur[3]], &block.name)
                }
            };
            if next[1..].contains(&0) {
                return Err(Error::Invalid {
                    what: "image".into(),
                    message: format!(
                        "frames of {h}x{w} are too small for the image encoder: nothing is left \
                         after {name}"
                    ),
                });
            }
            cur = next;
            let elems = cur.iter().product::<usize>();
            if elems > peak.0 {
                peak = (elems, name.clone());
            }
        }
        Ok((peak.0, peak.1, cur))
    }

    /// image (N, 3, D, H, W) -> (N, Cout, D, H', W'); taps get every stage by module path.
    /// Every tensor must fit one storage binding: windows that do not fit together are an
    /// error here, and [`Model::run`](super::Model::run) splits them into groups that do.
    pub fn forward(
        &self,
        b: &B,
        image: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let s = b.shape(image).to_vec();
        let &[n, 3, d, h, w] = s.as_slice() else {
            return Err(Error::shape(
                "image encoder",
                "frames of shape (N, 3, D, H, W)",
                format!("{s:?}"),
            ));
        };
        let (peak, _, _) = self.peak([d, h, w])?;
        if let Some(limit) = b.max_binding_bytes() {
            let needed = (n * peak) as u64 * 4;
            if needed > limit {
                // A limit error: `Model::run` answers it by splitting the windows.
                return Err(Error::Limit {
                    kind: crate::error::LimitKind::StorageBinding,
                    op: "image encoder",
                    what: "a storage binding (the windows' largest image-encoder tensor)",
                    needed,
                    limit,
                });
            }
        }
        self.forward_group(b, image, taps)
    }

    fn forward_group(
        &self,
        b: &B,
        image: &B::Tensor,
        taps: &mut Taps<B::Tensor>,
    ) -> Result<B::Tensor> {
        let s = b.shape(image).to_vec();
        let [n, d, h, w] = [s[0], s[2], s[3], s[4]];
        // BatchNorm3d before any zero padding: a per-channel affine of its own.
        let x = b.channel_affine(
            &b.to_f32(&b.reshape(image, &[n, 3, d, h * w])?)?,
            &self.bn3d[0],
            &self.bn3d[1],
            &self.bn3d[2],
            Activation::None,
        )?;
        let mut x = b.reshape(&b.to_storage(&x)?, &s)?;
        for stage in &self.stages {
            let name = match stage {
                Stage::Unit(name, u) => {
                    x = u.forward(b, &x)?;
                    name
                }
                Stage::Pool(name) => {
                    x = b.max_pool3d(&x, STAGE_POOL)?;
                    name
                }
                Stage::Inception(block) => {
                    x = block.forward(b, &x)?;
                    &block.name
                }
            };
            // The stored activation of conv_out is the encoder's own output.
            let tap = if name.ends_with(".conv_out") {
                &self.name
            } else {
                name
            };
            taps.record(tap, &x);
        }
        Ok(x)
    }
}
