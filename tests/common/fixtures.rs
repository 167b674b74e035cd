//! The golden fixtures: weights, inputs, stored activations and PyTorch's own f32 error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mmgcn::HostTensor;
use mmgcn::io::safetensors::WeightFile;
use mmgcn_reference::ErrorStats;

use super::in_ci;

pub struct Fixture {
    pub name: String,
    pub weights: WeightFile,
    pub io: WeightFile,
    /// Every tensor of `io`, decoded once.
    io_tensors: BTreeMap<String, HostTensor>,
    /// `torch_float32_vs_reference_max_abs_per_tensor`.
    pub torch_err: BTreeMap<String, f64>,
}

/// The golden tolerance: max-abs error vs the float64 reference at most this many times
/// PyTorch's own float32 error on the same case and tensor.
pub const RATIO: f64 = mmgcn::parity::GOLDEN_RATIO;

/// The golden tolerance of an executor that stores f16 ([`mmgcn::parity::GOLDEN_RATIO_F16`]
/// says why). Measured: 1,900-8,500 x PyTorch's f32 error over every stored tensor of the six
/// fixtures (most 3,000-5,000 x).
pub const F16_RATIO: f64 = mmgcn::parity::GOLDEN_RATIO_F16;

/// [`RATIO`], or [`F16_RATIO`] on the thread of an f16 executor's test.
pub fn ratio_bound() -> f64 {
    if super::f16_tolerance() {
        F16_RATIO
    } else {
        RATIO
    }
}

impl Fixture {
    pub fn tensor(&self, name: &str) -> &HostTensor {
        self.io_tensors
            .get(name)
            .unwrap_or_else(|| panic!("{}: no `{name}`", self.name))
    }

    /// Compares `got` with the stored tensor `key` (act.data_bn re-laid out as (N, C, T, V)),
    /// prints both error measures and the ratio to PyTorch's f32 error, fails above
    /// [`ratio_bound`]. For the logits it prints how many frames keep the reference's argmax.
    /// Returns the ratio.
    pub fn check(&self, who: &str, key: &str, got: &HostTensor) -> f64 {
        let want = if key == "act.data_bn" {
            let m = self.tensor("motion").shape();
            data_bn_as_nctv(self.tensor(key), m[1], m[3])
        } else {
            self.tensor(key).clone()
        };
        assert_eq!(got.shape(), want.shape(), "{}: {key} shape", self.name);
        let e = ErrorStats::between(got.data(), want.data());
        let torch = self.torch_err[key];
        let ratio = e.max_abs / torch;
        eprintln!(
            "{} {who} {key}: max abs {:.3e}, rel {:.3e}, torch f32 {torch:.3e}, ratio {ratio:.3}",
            self.name, e.max_abs, e.rel
        );
        if key == "logits" {
            let (same, frames) = mmgcn::metrics::same_argmax(got, &want).unwrap();
            eprintln!(
                "{} {who} logits: the same argmax on {same} of {frames} frames",
                self.name
            );
        }
        assert!(
            e.non_finite == 0 && ratio <= ratio_bound(),
            "{} on {who}: {key} max abs {:.3e} is {ratio:.2}x PyTorch's f32 error {torch:.3e}",
            self.name,
            e.max_abs
        );
        ratio
    }
}

/// The case `case` of the folder `dir` (`CASE.json`, `CASE.weights.safetensors`,
/// `CASE.io.safetensors`).
pub fn load(dir: &Path, case: &str) -> Fixture {
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{case}.json"))).expect("fixture json"),
    )
    .expect("fixture json parses");
    let torch_err = json["torch_float32_vs_reference_max_abs_per_tensor"]
        .as_object()
        .expect("per-tensor torch error")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_f64().expect("a number")))
        .collect();
    let io = WeightFile::open(dir.join(format!("{case}.io.safetensors"))).expect("io");
    let io_tensors = io
        .names()
        .map(|n| (n.to_string(), io.tensor(n).expect("io tensor")))
        .collect();
    Fixture {
        name: case.to_string(),
        weights: WeightFile::open(dir.join(format!("{case}.weights.safetensors")))
            .expect("weights"),
        io,
        io_tensors,
        torch_err,
    }
}

/// A committed tiny case (`tests/fixtures/tiny`).
pub fn tiny(case: &str) -> Fixture {
    load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny"),
        case,
    )
}

/// A committed variant case (`tests/fixtures/variants`, made by `training/golden.py` from the
/// training side's definitions in float64: the paper's variants the authors' code lacks).
pub fn variant(case: &str) -> Fixture {
    load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/variants"),
        case,
    )
}

/// A committed case in another layout (`tests/fixtures/layouts`, made by `training/golden.py`:
/// the authors' models in their IKEA ASM setting; the checkpoints carry their layout).
pub fn layout_case(case: &str) -> Fixture {
    load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/layouts"),
        case,
    )
}

/// Where the full-width cases are: `MMGCN_FIXTURES`, default `../shared/fixtures`.
pub fn dir() -> PathBuf {
    std::env::var_os("MMGCN_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures"))
}

/// A full-width case from `MMGCN_FIXTURES` (default `../shared/fixtures`); `None` (skip) when
/// absent outside CI, a failure under `CI=true`.
pub fn full(case: &str) -> Option<Fixture> {
    let dir = dir();
    if !dir.join(format!("{case}.json")).exists() {
        if in_ci() {
            panic!(
                "CI=true but fixture {case} is missing from {}",
                dir.display()
            );
        }
        eprintln!(
            "skipping: fixture {case} not in {} (set MMGCN_FIXTURES)",
            dir.display()
        );
        return None;
    }
    Some(load(&dir, case))
}

/// act.data_bn is stored (N, V*C, T) with channel v*C + c; ours is (N, C, T, V).
pub fn data_bn_as_nctv(stored: &HostTensor, c: usize, v: usize) -> HostTensor {
    let s = stored.shape();
    let (n, t) = (s[0], s[2]);
    HostTensor::from_fn([n, c, t, v], |i| {
        let vv = i % v;
        let tt = (i / v) % t;
        let cc = (i / (v * t)) % c;
        let nn = i / (v * t * c);
        stored.data()[(nn * v * c + vv * c + cc) * t + tt]
    })
}
