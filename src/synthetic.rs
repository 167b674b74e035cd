//! Seeded full-width checkpoints and inputs, for benchmarks on machines that hold no
//! checkpoint file: the authors' state-dict names and full-width shapes
//! (`src/synthetic/*.shapes`, generated from the golden fixtures' headers by
//! `tools/gen_synthetic_shapes.py`), with values drawn from a seed by an integer generator,
//! so that every machine builds the same bytes.
//!
//! Values: BatchNorm at identity (data_bn scaled to the inputs' spread), biases zero, the
//! learned adjacency `PA` uniform in [0, 0.2), `alpha` 0.5, and every other weight uniform in
//! +-1.7 gain / sqrt(fan-in) (about PyTorch's default variance times gain squared). The gain
//! of each model ([`gain`]) keeps the largest activation of a forward on [`motion`] and
//! [`frames`] between 100 and 3,000: within f16's range (65,504) and well above its
//! resolution. At gain 1 a random MMGCN's logits reach 5e10, which a trained model's batch
//! norms never let happen.
//!
//! ```
//! use mmgcn::model::ModelKind;
//! let file = mmgcn::synthetic::checkpoint(ModelKind::Pgcn, 1)?;
//! assert!(file.contains("l1.gcn1.PA"));
//! # Ok::<(), mmgcn::Error>(())
//! ```

use std::collections::BTreeMap;

use crate::HostTensor;
use crate::error::{Error, Result};
use crate::io::safetensors::{WeightFile, f32_bytes};
use crate::layout::Layout;
use crate::model::ModelKind;

/// Half-width of the seeded coordinates, in millimetres (the datasets' unit).
pub const MOTION_RANGE: f32 = 600.0;

/// `data_bn`'s running variance: that of coordinates uniform in +-[`MOTION_RANGE`].
const MOTION_VARIANCE: f32 = MOTION_RANGE * MOTION_RANGE / 3.0;

/// The names and full-width shapes of `kind`'s checkpoint, in name order.
pub fn shapes(kind: ModelKind) -> Vec<(&'static str, Vec<usize>)> {
    let text = match kind {
        ModelKind::Pgcn => include_str!("synthetic/pgcn.shapes"),
        ModelKind::Tfgcn => include_str!("synthetic/tfgcn.shapes"),
        ModelKind::Mmgcn => include_str!("synthetic/mmgcn.shapes"),
    };
    text.lines()
        .filter_map(|line| line.split_once('\t'))
        .map(|(name, dims)| {
            let dims = dims
                .split(',')
                .map(|d| d.parse().expect("a generated shapes file holds numbers"))
                .collect();
            (name, dims)
        })
        .collect()
}

/// The gain on the random conv weights of `kind` (see the module doc), from a bisection on
/// the largest activation (`calibrate_synthetic_gains` in tests/synthetic.rs, run by hand);
/// the activations grow steeply with it (TFGCN: 90 at 0.63, 690 at 0.67, 6,400 at 0.71).
pub fn gain(kind: ModelKind) -> f32 {
    match kind {
        ModelKind::Pgcn => 0.3162,
        ModelKind::Tfgcn => 0.669,
        ModelKind::Mmgcn => 0.669,
    }
}

/// The seeded full-width checkpoint of `kind` at its [`gain`].
pub fn checkpoint(kind: ModelKind, seed: u64) -> Result<WeightFile> {
    checkpoint_with_gain(kind, seed, gain(kind))
}

/// The seeded full-width checkpoint of `kind` with its random conv weights times `gain`.
pub fn checkpoint_with_gain(kind: ModelKind, seed: u64, gain: f32) -> Result<WeightFile> {
    let bytes = checkpoint_bytes(kind, seed, gain)?;
    WeightFile::from_bytes(&bytes, &format!("synthetic {kind} (seed {seed})"))
}

/// The same checkpoint as the bytes of a float32 safetensors file (for another reader, such
/// as PyTorch, to load the very weights).
pub fn checkpoint_bytes(kind: ModelKind, seed: u64, gain: f32) -> Result<Vec<u8>> {
    let tensors = tensors(kind, seed, gain);
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (*k, v)).collect();
    let meta = BTreeMap::from([(
        "synthetic".to_string(),
        format!("{kind} seed {seed} gain {gain}"),
    )]);
    f32_bytes(&named, &meta)
}

/// Every tensor of the seeded checkpoint, by name.
pub fn tensors(kind: ModelKind, seed: u64, gain: f32) -> Vec<(&'static str, HostTensor)> {
    shapes(kind)
        .into_iter()
        .enumerate()
        .map(|(k, (name, shape))| {
            let stream = mix(seed ^ mix(k as u64 + 1));
            (name, value(name, shape, stream, gain))
        })
        .collect()
}

/// The value of one tensor from its name and shape.
fn value(name: &str, shape: Vec<usize>, stream: u64, gain: f32) -> HostTensor {
    let fan_in = shape.iter().skip(1).product::<usize>().max(1);
    let constant = |v: f32| HostTensor::from_fn(shape.clone(), |_| v);
    if name.ends_with(".running_var") {
        let raw_input = name.starts_with("data_bn.");
        constant(if raw_input { MOTION_VARIANCE } else { 1.0 })
    } else if name.ends_with(".running_mean") || name.ends_with(".bias") {
        constant(0.0)
    } else if name.ends_with(".alpha") {
        constant(0.5)
    } else if name.ends_with(".PA") {
        uniform(&shape, stream, 0.0, 0.2)
    } else if shape.len() == 1 {
        constant(1.0)
    } else {
        let s = 1.7 * gain / (fan_in as f32).sqrt();
        uniform(&shape, stream, -s, s)
    }
}

/// `shapes` (a bimacs checkpoint's names and shapes: 26 nodes, 3 channels, 14 classes) as
/// they are in `layout`: `data_bn` over C*V, `PA` (S, V, V), the node-spanning convs' last
/// axis V, the first unit's convs taking C channels, the classifier's K classes. MMGCN's
/// sinusoidal encoding keeps its width (its frequencies per coordinate follow from C), so an
/// MMGCN of late fusion remaps as the others do.
pub fn remap_shapes<'a>(
    kind: ModelKind,
    shapes: impl IntoIterator<Item = (&'a str, Vec<usize>)>,
    layout: &Layout,
) -> Result<Vec<(&'a str, Vec<usize>)>> {
    let bimacs = Layout::bimacs();
    let (c0, v0, k0) = (bimacs.channels(), bimacs.num_nodes(), bimacs.num_classes());
    let (c, v, k) = (layout.channels(), layout.num_nodes(), layout.num_classes());
    let first_unit = format!("{}l1.gcn1.", kind.encoder_prefix());
    let classifier = [
        "classifier.out.0.weight",
        "head.convpsp.4.weight",
        "head.convpsp.4.bias",
    ];
    Ok(shapes
        .into_iter()
        .map(|(name, mut shape)| {
            if name.starts_with("data_bn.") {
                shape = vec![c * v];
            } else if name.ends_with(".PA") {
                shape = vec![shape[0], v, v];
            } else {
                if shape.len() == 4 && shape[3] == v0 {
                    shape[3] = v;
                }
                if name.starts_with(&first_unit) && shape.len() == 4 && shape[1] == c0 {
                    shape[1] = c;
                }
                if classifier.contains(&name) && shape[0] == k0 {
                    shape[0] = k;
                }
            }
            (name, shape)
        })
        .collect())
}

/// A seeded checkpoint of `kind` in `layout` with the names and (bimacs) widths of `base`,
/// carrying the layout in its metadata: any node count, 2-D or 3-D, any classes.
pub fn layout_checkpoint(
    kind: ModelKind,
    base: &WeightFile,
    layout: &Layout,
    seed: u64,
    gain: f32,
) -> Result<WeightFile> {
    let nodes = layout.num_nodes();
    let names = base
        .names()
        .map(|n| (n, base.info(n).expect("listed").shape.clone()));
    let tensors: Vec<(&str, HostTensor)> = remap_shapes(kind, names, layout)?
        .into_iter()
        .enumerate()
        .map(|(i, (name, shape))| {
            let stream = mix(seed ^ mix(i as u64 + 1));
            let mut t = value(name, shape, stream, gain);
            let scale = node_scale(name, nodes);
            t.data_mut().iter_mut().for_each(|x| *x *= scale);
            (name, t)
        })
        .collect();
    let named: Vec<(&str, &HostTensor)> = tensors.iter().map(|(k, v)| (*k, v)).collect();
    let meta = BTreeMap::from([
        (crate::layout::METADATA_KEY.to_string(), layout.to_json()),
        (
            "synthetic".to_string(),
            format!("{kind} seed {seed} gain {gain}"),
        ),
    ]);
    let bytes = f32_bytes(&named, &meta)?;
    WeightFile::from_bytes(
        &bytes,
        &format!("synthetic {kind} in {} (seed {seed})", layout.name()),
    )
}

/// [`layout_checkpoint`] at the gain that keeps the largest activation of a reference forward
/// on [`layout_motion`] (N = 1, `frames` frames, MMGCN with `image`) between 100 and 3,000, as
/// [`gain`] does for the full-width bimacs checkpoints: a bisection of 12 reference forwards.
pub fn calibrated_layout_checkpoint(
    kind: ModelKind,
    base: &WeightFile,
    layout: &Layout,
    seed: u64,
    (frames, image): (usize, Option<&HostTensor>),
) -> Result<WeightFile> {
    use crate::backend::{Backend, BackendImpl, Reference};
    use crate::model::{Model, Taps};
    let motion = Reference.upload_f32(&layout_motion(seed, 1, frames, layout))?;
    let image = image
        .map(|i| Reference.upload(&i.batch(0, 1)))
        .transpose()?;
    let largest = |file: &WeightFile| -> Result<f64> {
        let model = Model::load(file, &Reference, None, Some(kind))?;
        let mut taps = Taps::all();
        let logits = model.forward(&Reference, &motion, image.as_ref(), &mut taps)?;
        let mut all = taps.tensors.iter().map(|(_, t)| t).collect::<Vec<_>>();
        all.push(&logits);
        let max = all
            .into_iter()
            .map(|t| {
                Reference
                    .download(t)
                    .map(|h| h.data().iter().fold(0f64, |m, v| m.max(v.abs() as f64)))
            })
            .collect::<Result<Vec<f64>>>()?;
        Ok(max.into_iter().fold(0.0, f64::max))
    };
    let (mut lo, mut hi, mut mid) = (0.02f32, 2.0f32, 0.0f32);
    for _ in 0..12 {
        mid = (lo * hi).sqrt();
        let v = largest(&layout_checkpoint(kind, base, layout, seed, mid)?)?;
        if !v.is_finite() || v > 3000.0 {
            hi = mid;
        } else if v < 100.0 {
            lo = mid;
        } else {
            break;
        }
    }
    layout_checkpoint(kind, base, layout, seed, mid)
}

/// How much a tensor is scaled on a graph of `nodes` nodes, so that a graph aggregation (a
/// sum over the nodes) grows an activation by as much as on bimacs's 26: the learned
/// adjacency `PA` by 26 / V; PGCN's attention (a sigmoid, about 1/2 per entry, summed over V,
/// plus the identity) through its consumer `conv_d` by 14 / (V / 2 + 1); CTR-GC's refined
/// adjacency (entries of either sign) through `conv4` by sqrt(26 / V). Without it a random
/// 64-node model's activations grow past f16's range within ten units, which a trained
/// model's batch norms never let happen.
fn node_scale(name: &str, nodes: usize) -> f32 {
    let r = 26.0 / nodes as f32;
    if name.ends_with(".PA") {
        r
    } else if name.contains(".gcn1.conv_d.") && name.ends_with(".weight") {
        // The attention's column sum: V / 2 from the sigmoid, 1 from the identity subset.
        (0.5 * 26.0 + 1.0) / (0.5 * nodes as f32 + 1.0)
    } else if name.contains(".gcn1.convs.") && name.ends_with(".conv4.weight") {
        r.sqrt()
    } else {
        1.0
    }
}

/// A layout of `nodes` nodes linked as a chain (node i to i - 1), `coordinates`-D, with
/// `classes` classes: what the node-count sweeps and benchmarks run.
pub fn chain_layout(nodes: usize, coordinates: usize, classes: usize) -> Result<Layout> {
    Layout::new(
        &format!("chain{nodes}_{coordinates}d"),
        (0..nodes).map(|i| format!("n{i}")).collect(),
        (1..nodes).map(|i| (i, i - 1)).collect(),
        coordinates,
        false,
        (0..classes).map(|i| format!("c{i}")).collect(),
    )
}

/// Seeded motion (N, C, T, V, 1) in `layout`'s channels and nodes, uniform in
/// +-[`MOTION_RANGE`], window i seeded as in [`motion`].
pub fn layout_motion(seed: u64, n: usize, t: usize, layout: &Layout) -> HostTensor {
    seeded_motion(seed, n, [layout.channels(), t, layout.num_nodes()])
}

/// Windows (1, C, T, V, 1), window i from its own stream of (seed, i, T).
fn seeded_motion(seed: u64, n: usize, [c, t, v]: [usize; 3]) -> HostTensor {
    stack((0..n).map(|i| {
        let stream = mix(seed ^ mix(0x6d6f_7469_6f6e ^ ((i as u64) << 32) ^ t as u64));
        uniform(&[1, c, t, v, 1], stream, -MOTION_RANGE, MOTION_RANGE)
    }))
}

/// Seeded motion (N, 3, T, 26, 1) in millimetres, uniform in +-[`MOTION_RANGE`]. Window i is
/// the same at every N (its stream depends on (seed, i, T) alone), so a batch's first windows
/// are a smaller batch.
pub fn motion(seed: u64, n: usize, t: usize, nodes: usize) -> HostTensor {
    seeded_motion(seed, n, [3, t, nodes])
}

/// Seeded camera frames (N, 3, frames, H, W) in [0, 1], window i seeded as in [`motion`].
pub fn frames(seed: u64, n: usize, frames: usize, (h, w): (usize, usize)) -> HostTensor {
    stack((0..n).map(|i| {
        let stream = mix(seed ^ mix(0x6672_616d_6573 ^ ((i as u64) << 32) ^ frames as u64));
        uniform(&[1, 3, frames, h, w], stream, 0.0, 1.0)
    }))
}

/// Windows `idx` of a batched tensor (N, ...), in that order.
pub fn windows(x: &HostTensor, idx: &[usize]) -> Result<HostTensor> {
    let n = x.shape().first().copied().unwrap_or(0);
    if let Some(&bad) = idx.iter().find(|&&i| i >= n) {
        return Err(Error::Invalid {
            what: "window index".into(),
            message: format!("expected below the batch size {n}, found {bad}"),
        });
    }
    let per = x.numel() / n.max(1);
    let mut shape = x.shape().to_vec();
    shape[0] = idx.len();
    let data = idx
        .iter()
        .flat_map(|&i| x.data()[i * per..(i + 1) * per].iter().copied())
        .collect();
    Ok(HostTensor::new(shape, data))
}

/// Tensors (k, ...) of one shape past axis 0, stacked along axis 0.
pub fn stack(parts: impl IntoIterator<Item = HostTensor>) -> HostTensor {
    let parts: Vec<HostTensor> = parts.into_iter().collect();
    let Some(first) = parts.first() else {
        return HostTensor::zeros(vec![0]);
    };
    let mut shape = first.shape().to_vec();
    shape[0] = parts.iter().map(|p| p.shape()[0]).sum();
    let data = parts
        .iter()
        .flat_map(|p| p.data().iter().copied())
        .collect();
    HostTensor::new(shape, data)
}

/// Uniform values in [lo, hi) from `stream` (xorshift64, 24-bit mantissas).
fn uniform(shape: &[usize], stream: u64, lo: f32, hi: f32) -> HostTensor {
    // xorshift64 has no zero state; mix() of anything is non-zero with overwhelming odds.
    let mut state = stream | 1;
    HostTensor::from_fn(shape.to_vec(), |_| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
    })
}

/// splitmix64's finaliser: independent streams from nearby seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
