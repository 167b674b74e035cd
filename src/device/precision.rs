//! Storage precision: how a context stores activations. `f32` is the default; `f16` halves the
//! bytes of every activation the kernels read and write on adapters with `SHADER_F16`, while
//! each kernel still computes and accumulates in f32: it widens what it loads and rounds what
//! it stores. Weights stay f32 in every context (`alias Weight = f32;`: rounding BN-folded
//! weights costs more than every stored activation together). One WGSL source serves both:
//! every kernel names its storage element `Elem` (`alias Elem = f32;`), and an f16 context
//! compiles it with that alias retyped.

use std::borrow::Cow;
use std::fmt;

use crate::error::{Error, Result};

/// The element type of a context's tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    /// 4 bytes an element (the default; what the weights are trained in).
    #[default]
    F32,
    /// IEEE half precision, 2 bytes an element; f32 arithmetic inside the kernels.
    F16,
}

/// The line every kernel declares its storage element type with (`kernels/*.wgsl`).
const ALIAS_F32: &str = "alias Elem = f32;";
const ALIAS_F16: &str = "alias Elem = f16;";

impl Precision {
    /// The environment variable that chooses the precision: `f32` or `f16`.
    pub const ENV: &'static str = "MMGCN_PRECISION";

    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
        }
    }

    /// `f32` or `f16` (any case).
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f32" => Ok(Self::F32),
            "f16" => Ok(Self::F16),
            _ => Err(Error::Invalid {
                what: "precision".into(),
                message: format!("expected f32 or f16, found {s:?}"),
            }),
        }
    }

    /// `MMGCN_PRECISION` when set and not empty; an error naming the variable when it is not
    /// a precision.
    pub fn from_env() -> Result<Option<Self>> {
        super::env::parse_env(Self::ENV, Self::parse)
    }

    /// Bytes per stored element.
    pub fn element_bytes(self) -> u64 {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
        }
    }

    /// Bytes a tensor of `numel` elements occupies, rounded up to whole 4-byte words (what
    /// storage bindings and buffer copies are sized in).
    pub fn tensor_bytes(self, numel: usize) -> u64 {
        (numel as u64 * self.element_bytes()).div_ceil(4) * 4
    }

    /// `data` as this precision's little-endian bytes, padded to whole words. f16 rounds to
    /// nearest even; values beyond f16's range (65504) become infinite.
    pub fn encode(self, data: &[f32]) -> Vec<u8> {
        match self {
            Self::F32 => bytemuck::cast_slice(data).to_vec(),
            Self::F16 => {
                let mut bytes: Vec<u8> = data
                    .iter()
                    .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                    .collect();
                bytes.resize(self.tensor_bytes(data.len()) as usize, 0);
                bytes
            }
        }
    }

    /// The first `numel` elements of `bytes` (which hold at least that many) as f32.
    pub fn decode(self, bytes: &[u8], numel: usize) -> Vec<f32> {
        match self {
            Self::F32 => bytemuck::pod_collect_to_vec(&bytes[..numel * 4]),
            Self::F16 => bytes[..numel * 2]
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
        }
    }

    /// `data` as this precision stores it: each value rounded to f16, or itself for f32 (so
    /// that a reference can compute on exactly what an f16 context's kernels read).
    pub fn round(self, data: &[f32]) -> Vec<f32> {
        self.decode(&self.encode(data), data.len())
    }

    /// A 4-byte word of NaNs of this precision (one f32, or two f16), to poison outputs with.
    pub fn nan_word(self) -> u32 {
        match self {
            Self::F32 => f32::NAN.to_bits(),
            Self::F16 => 0x7e00_7e00,
        }
    }

    /// `source` (the kernel file `file`) as this precision compiles it: unchanged for f32, and for a
    /// kernel that binds no float arrays (`fill` writes words); for f16, `enable f16;` first
    /// and the `Elem` alias retyped. A kernel with f32 arrays but no alias line is an error (it
    /// would silently stay f32 and misread f16 tensors).
    pub fn specialise<'a>(self, file: &str, source: &'a str) -> Result<Cow<'a, str>> {
        let binds_floats = source.contains("array<f32>") || source.contains("array<vec");
        if self == Self::F32 || (!binds_floats && !source.contains(ALIAS_F32)) {
            return Ok(Cow::Borrowed(source));
        }
        if !source.contains(ALIAS_F32) {
            return Err(Error::Invalid {
                what: file.into(),
                message: format!(
                    "expected the line `{ALIAS_F32}` (every storage binding of element type \
                     Elem) so that it can be compiled for f16 storage; found none"
                ),
            });
        }
        Ok(Cow::Owned(format!(
            "enable f16;\n{}",
            source.replacen(ALIAS_F32, ALIAS_F16, 1)
        )))
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_round_trips_to_nearest_and_pads_to_words() {
        let data = [1.0f32, -2.5, 1.0 + 1.0 / 4096.0, 70000.0, 1e-8];
        let bytes = Precision::F16.encode(&data);
        assert_eq!(bytes.len(), 12, "5 halves padded to 3 words");
        let back = Precision::F16.decode(&bytes, data.len());
        assert_eq!(back[..2], [1.0, -2.5]);
        assert_eq!(back[2], 1.0, "1 + 2^-12 rounds to 1 in f16");
        assert!(back[3].is_infinite(), "beyond f16's range");
        assert_eq!(back[4], 0.0, "below f16's smallest subnormal");
        let f32s = Precision::F32.decode(&Precision::F32.encode(&data), data.len());
        assert_eq!(f32s, data);
    }

    #[test]
    fn specialising_retypes_the_alias_and_refuses_a_kernel_without_one() {
        let src =
            "// x: (N)\nalias Elem = f32;\n@group(0) @binding(0) var<storage> x: array<Elem>;";
        assert_eq!(Precision::F32.specialise("k", src).unwrap(), src);
        let f16 = Precision::F16.specialise("k", src).unwrap();
        assert!(f16.starts_with("enable f16;\n") && f16.contains("alias Elem = f16;"));
        let e = Precision::F16
            .specialise(
                "kernels/shared/elementwise.wgsl",
                "@group(0) @binding(0) var<storage> x: array<f32>;",
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("kernels/shared/elementwise.wgsl") && e.contains("alias Elem = f32;"),
            "{e}"
        );
        let words = "@group(0) @binding(0) var<storage, read_write> y: array<u32>;";
        assert_eq!(Precision::F16.specialise("fill", words).unwrap(), words);
    }

    #[test]
    fn parsing_names_what_it_expected() {
        assert_eq!(Precision::parse(" F16 ").unwrap(), Precision::F16);
        let e = Precision::parse("bf16").unwrap_err().to_string();
        assert!(
            e.contains("expected f32 or f16") && e.contains("bf16"),
            "{e}"
        );
    }
}
