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
use crate::model::ModelKind;
use crate::weights::{WeightFile, f32_bytes};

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

/// Seeded motion (N, 3, T, 26, 1) in millimetres, uniform in +-[`MOTION_RANGE`]. Window i is
/// the same at every N (its stream depends on (seed, i, T) alone), so a batch's first windows
/// are a smaller batch.
pub fn motion(seed: u64, n: usize, t: usize, nodes: usize) -> HostTensor {
    stack((0..n).map(|i| {
        let stream = mix(seed ^ mix(0x6d6f_7469_6f6e ^ ((i as u64) << 32) ^ t as u64));
        uniform(&[1, 3, t, nodes, 1], stream, -MOTION_RANGE, MOTION_RANGE)
    }))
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
