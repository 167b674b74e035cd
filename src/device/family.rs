//! Kernel families: which set of WGSL kernels a context runs. The `cpu` family (`kernels/`) is
//! shaped for CPU adapters such as lavapipe, where every storage load is a loop over SIMD lanes
//! and barriers cost more than they save: big register blocks, no workgroup memory. The `gpu`
//! family (`kernels/gpu/`) is shaped for SIMT GPUs: 256-invocation workgroups, tiles staged in
//! workgroup memory, a few accumulators per invocation. Ops without a kernel of their own in
//! the `gpu` family run the shared one.

use std::fmt;

use crate::error::{Error, Result};

/// The kernel family a context runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelFamily {
    /// `kernels/*.wgsl`: register-blocked, no workgroup memory (CPU adapters).
    Cpu,
    /// `kernels/gpu/*.wgsl`: workgroup-memory tiles (hardware GPUs).
    Gpu,
}

impl KernelFamily {
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Gpu => "gpu",
        }
    }
}

impl fmt::Display for KernelFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The environment variable `name` parsed by `parse` when it is set and not empty; an error
/// naming the variable when it does not parse.
pub(crate) fn parse_env<T>(name: &str, parse: fn(&str) -> Result<T>) -> Result<Option<T>> {
    match std::env::var(name) {
        Ok(v) if !v.trim().is_empty() => parse(&v).map(Some).map_err(|e| Error::Invalid {
            what: name.into(),
            message: e.to_string(),
        }),
        _ => Ok(None),
    }
}

/// Which family to run: `Auto` picks by the adapter's type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum KernelChoice {
    /// `cpu` on CPU-type adapters, `gpu` on every other.
    #[default]
    Auto,
    Cpu,
    Gpu,
}

impl KernelChoice {
    /// The environment variable that forces a family: `gpu`, `cpu` or `auto`.
    pub const ENV: &'static str = "MMGCN_KERNELS";

    /// `gpu`, `cpu` or `auto` (any case).
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "gpu" => Ok(Self::Gpu),
            _ => Err(Error::Invalid {
                what: "kernel family".into(),
                message: format!("expected gpu, cpu or auto, found {s:?}"),
            }),
        }
    }

    /// `MMGCN_KERNELS` when set and not empty; an error naming the variable when it is not a
    /// family.
    pub fn from_env() -> Result<Option<Self>> {
        parse_env(Self::ENV, Self::parse)
    }

    /// The family for an adapter of type `device_type`.
    pub fn resolve(self, device_type: wgpu::DeviceType) -> KernelFamily {
        match self {
            Self::Cpu => KernelFamily::Cpu,
            Self::Gpu => KernelFamily::Gpu,
            Self::Auto if device_type == wgpu::DeviceType::Cpu => KernelFamily::Cpu,
            Self::Auto => KernelFamily::Gpu,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_follows_the_adapter_type_and_a_forced_family_does_not() {
        use wgpu::DeviceType::*;
        assert_eq!(KernelChoice::Auto.resolve(Cpu), KernelFamily::Cpu);
        for t in [DiscreteGpu, IntegratedGpu, VirtualGpu, Other] {
            assert_eq!(KernelChoice::Auto.resolve(t), KernelFamily::Gpu);
            assert_eq!(KernelChoice::Cpu.resolve(t), KernelFamily::Cpu);
        }
        assert_eq!(KernelChoice::Gpu.resolve(Cpu), KernelFamily::Gpu);
    }

    #[test]
    fn parsing_names_what_it_expected() {
        assert_eq!(KernelChoice::parse(" GPU ").unwrap(), KernelChoice::Gpu);
        let e = KernelChoice::parse("simt").unwrap_err().to_string();
        assert!(
            e.contains("expected gpu, cpu or auto") && e.contains("simt"),
            "{e}"
        );
    }
}
