//! Kernel families: which set of WGSL kernels a context runs, named by their shape. The
//! `blocked` family (`kernels/blocked/`) is shaped for CPU adapters such as lavapipe, where
//! every storage load is a loop over SIMD lanes and barriers cost more than they save: big
//! register blocks, no workgroup memory. The `tiled` family (`kernels/tiled/`) is shaped for
//! SIMT GPUs: 256-invocation workgroups, tiles staged in workgroup memory, a few accumulators
//! per invocation. The `coop` family (`kernels/coop/`) runs the GEMM-shaped convs on
//! cooperative matrices (tensor cores) where the adapter reports a 16 x 16 x 16 or 8 x 8 x 8
//! f16 -> f32 configuration, checked against the tiled family before it is first used, and the tiled
//! family's kernels for every other op; `coop-emulated` runs the same kernels with each
//! cooperative operation emulated, on any adapter with f16. All run the kernels of
//! `kernels/shared/` for every op they have no kernel of their own for.

use std::fmt;

use super::env::parse_env;
use super::precision::Precision;
use crate::error::{Error, Result};

/// The kernel family a context runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelFamily {
    /// `kernels/blocked/`: register blocks, no workgroup memory (CPU adapters).
    Blocked,
    /// `kernels/tiled/`: workgroup-memory tiles (hardware GPUs).
    Tiled,
    /// `kernels/coop/`: the convs on cooperative matrices, the rest as `Tiled`.
    Coop,
    /// `kernels/coop/*_emulated.wgsl`: `Coop`'s kernels, their cooperative operations
    /// emulated (any adapter with f16), the rest as `Tiled`.
    CoopEmulated,
}

impl KernelFamily {
    pub fn name(self) -> &'static str {
        match self {
            Self::Blocked => "blocked",
            Self::Tiled => "tiled",
            Self::Coop => "coop",
            Self::CoopEmulated => "coop-emulated",
        }
    }

    /// The family whose kernels run the ops this one has none of its own for: the coop
    /// families have only their convs.
    pub fn fallback(self) -> KernelFamily {
        match self {
            Self::Coop | Self::CoopEmulated => Self::Tiled,
            other => other,
        }
    }
}

impl fmt::Display for KernelFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which family to run: `Auto` picks by the adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum KernelChoice {
    /// `blocked` on CPU-type adapters; on every other `coop` where the adapter has
    /// cooperative matrices the family fits (its self-check decides before first use),
    /// else `tiled`.
    #[default]
    Auto,
    Blocked,
    Tiled,
    Coop,
    CoopEmulated,
}

impl KernelChoice {
    /// The environment variable that forces a family: `tiled`, `blocked`, `coop`,
    /// `coop-emulated` or `auto`.
    pub const ENV: &'static str = "MMGCN_KERNELS";

    /// `tiled`, `blocked`, `coop`, `coop-emulated` or `auto` (any case). The old spellings
    /// `gpu` (tiled) and `cpu` (blocked) are still read, for one release.
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "blocked" | "cpu" => Ok(Self::Blocked),
            "tiled" | "gpu" => Ok(Self::Tiled),
            "coop" => Ok(Self::Coop),
            "coop-emulated" | "coop_emulated" => Ok(Self::CoopEmulated),
            _ => Err(Error::Invalid {
                what: "kernel family".into(),
                message: format!(
                    "expected tiled, blocked, coop, coop-emulated or auto, found {s:?}"
                ),
            }),
        }
    }

    /// `MMGCN_KERNELS` when set and not empty; an error naming the variable when it is not a
    /// family.
    pub fn from_env() -> Result<Option<Self>> {
        parse_env(Self::ENV, Self::parse)
    }

    /// The family for an adapter of type `device_type` whose cooperative matrices
    /// (`coop`: [`CoopSupport::of`]) are what they are; `coop` asked of an adapter without
    /// what the family needs is an error naming what the adapter has.
    #[cfg(feature = "gpu")]
    pub fn resolve(
        self,
        device_type: wgpu::DeviceType,
        coop: &CoopSupport,
    ) -> Result<KernelFamily> {
        Ok(match self {
            Self::Blocked => KernelFamily::Blocked,
            Self::Tiled => KernelFamily::Tiled,
            Self::CoopEmulated => KernelFamily::CoopEmulated,
            Self::Coop => match coop {
                CoopSupport::Fits(_) => KernelFamily::Coop,
                CoopSupport::Lacks(what) => {
                    return Err(Error::Invalid {
                        what: "kernel family coop".into(),
                        message: what.clone(),
                    });
                }
            },
            Self::Auto if device_type == wgpu::DeviceType::Cpu => KernelFamily::Blocked,
            Self::Auto if matches!(coop, CoopSupport::Fits(_)) => KernelFamily::Coop,
            Self::Auto => KernelFamily::Tiled,
        })
    }
}

/// Whether an adapter has what the coop family needs: a 16 x 16 x 16 or an 8 x 8 x 8
/// cooperative-matrix configuration of f16 inputs and f32 accumulators, and the features its
/// kernels use.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CoopSupport {
    /// The fragment size (M = N = K) the family's kernels take on it: 16 where the adapter
    /// reports both.
    Fits(u32),
    /// What it lacks, and what it reports.
    Lacks(String),
}

impl CoopSupport {
    /// The fragment sizes the coop kernels are written for (`tools/gen_coop_kernels.py`), in
    /// the order of preference.
    pub const FRAG_SIZES: [u32; 2] = [16, 8];

    /// From the adapter's reported configurations and features.
    #[cfg(feature = "gpu")]
    pub fn of(configs: &[wgpu::CooperativeMatrixProperties], features: wgpu::Features) -> Self {
        use wgpu::CooperativeScalarType::{F16, F32};
        use wgpu::Features as F;
        let fits = |frag: u32| {
            configs.iter().any(|c| {
                (c.m_size, c.n_size, c.k_size) == (frag, frag, frag)
                    && c.ab_type == F16
                    && c.cr_type == F32
            })
        };
        let needed = F::EXPERIMENTAL_COOPERATIVE_MATRIX | F::SHADER_F16 | F::SUBGROUP;
        let frag = Self::FRAG_SIZES.into_iter().find(|&f| fits(f));
        if let Some(frag) = frag.filter(|_| features.contains(needed)) {
            return Self::Fits(frag);
        }
        let reported = if configs.is_empty() {
            "no cooperative-matrix configuration".to_string()
        } else {
            let list: Vec<String> = configs
                .iter()
                .map(|c| {
                    format!(
                        "{}x{}x{} {:?} -> {:?}",
                        c.m_size, c.n_size, c.k_size, c.ab_type, c.cr_type
                    )
                })
                .collect();
            format!("the configurations {}", list.join(", "))
        };
        let missing = needed - features;
        let features = if missing.is_empty() {
            String::new()
        } else {
            format!(" and lacks the features {missing:?}")
        };
        Self::Lacks(format!(
            "expected an adapter with a 16x16x16 or 8x8x8 F16 -> F32 cooperative-matrix \
             configuration and the features {needed:?}; the adapter reports {reported}{features}"
        ))
    }
}

/// The limits a context opens its device with: the adapter's own, or the adapter's lowered to
/// no more than another GPU's, so that a kernel beyond that GPU's limits fails here (in
/// wgpu's validation of the pipeline, or in the op's own workgroup check) as it would there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LimitCeiling {
    /// The adapter's own limits.
    #[default]
    Adapter,
    /// No higher than an NVIDIA H100's compute limits under Vulkan: 48 KiB of workgroup
    /// memory, 1024 invocations per workgroup, workgroup size (1024, 1024, 64), 65,535
    /// workgroups per dimension, 64 KiB uniform bindings, 256 bytes of immediates.
    H100,
}

impl LimitCeiling {
    /// Parses `adapter` or `h100` (any case, surrounding spaces ignored).
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "adapter" => Ok(Self::Adapter),
            "h100" => Ok(Self::H100),
            _ => Err(Error::Invalid {
                what: "limits".into(),
                message: format!("expected adapter or h100, found {s:?}"),
            }),
        }
    }

    /// The environment variable that sets the ceiling: `adapter` or `h100`.
    pub const ENV: &'static str = "MMGCN_LIMITS";

    /// `MMGCN_LIMITS` when set and not empty; an error naming the variable when it is not a
    /// ceiling.
    pub fn from_env() -> Result<Option<Self>> {
        parse_env(Self::ENV, Self::parse)
    }
}

/// How to open a context beyond the adapter: which kernel family runs, how tensors are
/// stored and under which limits. The default is the adapter type's family, f32, the
/// adapter's own limits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeviceOptions {
    pub kernels: KernelChoice,
    pub precision: Precision,
    pub limits: LimitCeiling,
}

impl DeviceOptions {
    /// `MMGCN_KERNELS`, `MMGCN_PRECISION` and `MMGCN_LIMITS` where set, else the defaults.
    pub fn from_env() -> Result<Self> {
        Ok(Self {
            kernels: KernelChoice::from_env()?.unwrap_or_default(),
            precision: Precision::from_env()?.unwrap_or_default(),
            limits: LimitCeiling::from_env()?.unwrap_or_default(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(feature = "gpu")]
    fn auto_follows_the_adapter_type_and_a_forced_family_does_not() {
        use wgpu::DeviceType::*;
        let none = CoopSupport::of(&[], wgpu::Features::SHADER_F16);
        let resolve = |c: KernelChoice, t, coop: &CoopSupport| c.resolve(t, coop).unwrap();
        assert_eq!(
            resolve(KernelChoice::Auto, Cpu, &none),
            KernelFamily::Blocked
        );
        for t in [DiscreteGpu, IntegratedGpu, VirtualGpu, Other] {
            assert_eq!(resolve(KernelChoice::Auto, t, &none), KernelFamily::Tiled);
            assert_eq!(
                resolve(KernelChoice::Auto, t, &CoopSupport::Fits(16)),
                KernelFamily::Coop
            );
            assert_eq!(
                resolve(KernelChoice::Blocked, t, &none),
                KernelFamily::Blocked
            );
        }
        assert_eq!(
            resolve(KernelChoice::Tiled, Cpu, &none),
            KernelFamily::Tiled
        );
        assert_eq!(
            resolve(KernelChoice::CoopEmulated, Cpu, &none),
            KernelFamily::CoopEmulated
        );
    }

    #[test]
    #[cfg(feature = "gpu")]
    fn coop_names_what_the_adapter_reports() {
        use wgpu::CooperativeScalarType::{F16, F32};
        let config = |m: u32, ab, cr| wgpu::CooperativeMatrixProperties {
            m_size: m,
            n_size: m,
            k_size: m,
            ab_type: ab,
            cr_type: cr,
            saturating_accumulation: false,
        };
        let all = wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX
            | wgpu::Features::SHADER_F16
            | wgpu::Features::SUBGROUP;
        assert_eq!(
            CoopSupport::of(&[config(16, F16, F32)], all),
            CoopSupport::Fits(16)
        );
        // 8 x 8 (Apple's simdgroup matrices) where that is what there is; 16 where both are.
        let eight = config(8, F16, F32);
        assert_eq!(CoopSupport::of(&[eight], all), CoopSupport::Fits(8));
        let both = [eight, config(16, F16, F32)];
        assert_eq!(CoopSupport::of(&both, all), CoopSupport::Fits(16));
        let e = KernelChoice::Coop
            .resolve(
                wgpu::DeviceType::Cpu,
                &CoopSupport::of(&[], wgpu::Features::SHADER_F16),
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("reports no cooperative-matrix configuration"),
            "{e}"
        );
        // f32 inputs and f16 accumulators are named, not taken.
        let CoopSupport::Lacks(e) =
            CoopSupport::of(&[config(8, F32, F32), config(16, F16, F16)], all)
        else {
            panic!("8x8 f32 and 16x16 f16 -> f16 do not fit")
        };
        assert!(e.contains("8x8x8 F32 -> F32, 16x16x16 F16 -> F16"), "{e}");
        let CoopSupport::Lacks(e) =
            CoopSupport::of(&[config(16, F16, F32)], wgpu::Features::SHADER_F16)
        else {
            panic!("no SUBGROUP")
        };
        assert!(
            e.contains("lacks the features") && e.contains("SUBGROUP"),
            "{e}"
        );
    }

    #[test]
    fn parsing_names_what_it_expected() {
        assert_eq!(KernelChoice::parse(" Tiled ").unwrap(), KernelChoice::Tiled);
        // The old spellings, for one release.
        assert_eq!(KernelChoice::parse("gpu").unwrap(), KernelChoice::Tiled);
        assert_eq!(KernelChoice::parse("cpu").unwrap(), KernelChoice::Blocked);
        assert_eq!(LimitCeiling::parse(" H100").unwrap(), LimitCeiling::H100);
        let e = LimitCeiling::parse("a100").unwrap_err().to_string();
        assert!(
            e.contains("expected adapter or h100") && e.contains("a100"),
            "{e}"
        );
        let e = KernelChoice::parse("simt").unwrap_err().to_string();
        assert!(
            e.contains("expected tiled, blocked, coop, coop-emulated or auto")
                && e.contains("simt"),
            "{e}"
        );
    }
}
