//! Which adapter to run on: listing, ranking and choosing.

use std::fmt;

use crate::error::{Error, Result};

/// Features used when the adapter has them; never required (lavapipe is first-class).
pub const OPTIONAL_FEATURES: wgpu::Features = wgpu::Features::SHADER_F16
    .union(wgpu::Features::SUBGROUP)
    .union(wgpu::Features::TIMESTAMP_QUERY)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS);

/// What the caller wants to run on.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum AdapterChoice {
    /// The best adapter: discrete > integrated > virtual / other > CPU.
    #[default]
    Auto,
    /// A hardware adapter (anything but a CPU one), or an error.
    Hardware,
    /// The CPU fallback adapter (Mesa's lavapipe, WARP, SwiftShader).
    Fallback,
    /// The first adapter whose name contains this (case-insensitive).
    Named(String),
}

impl AdapterChoice {
    /// The environment variable that names an adapter by substring of its name.
    pub const ENV: &'static str = "MMGCN_ADAPTER";

    /// `MMGCN_ADAPTER` when set and not empty: `auto`, `gpu`, `fallback`, or a name substring.
    pub fn from_env() -> Option<Self> {
        let v = std::env::var(Self::ENV).ok()?;
        let v = v.trim();
        if v.is_empty() {
            return None;
        }
        Some(Self::parse(v))
    }

    /// `auto`, `gpu`, `fallback`, or anything else as a name substring.
    pub fn parse(s: &str) -> Self {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Self::Auto,
            "gpu" | "hardware" => Self::Hardware,
            // "software": its old spelling, read for one more release.
            "fallback" | "software" => Self::Fallback,
            _ => Self::Named(s.to_string()),
        }
    }

    /// Picks from `adapters`; returns its index and why it was picked.
    pub fn pick(&self, adapters: &[AdapterSummary]) -> Result<(usize, String)> {
        let available = || {
            if adapters.is_empty() {
                "none".to_string()
            } else {
                adapters
                    .iter()
                    .map(|a| a.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            }
        };
        let best_of = |filter: &dyn Fn(&AdapterSummary) -> bool| {
            adapters
                .iter()
                .enumerate()
                .filter(|(_, a)| filter(a))
                // Highest rank wins; among equals the first listed (enumeration order).
                .min_by_key(|(i, a)| (std::cmp::Reverse(device_type_rank(a.device_type)), *i))
                .map(|(i, _)| i)
        };
        let (index, why) = match self {
            Self::Auto => (
                best_of(&|_| true),
                "best device type (discrete > integrated > other > CPU)".to_string(),
            ),
            Self::Hardware => (
                best_of(&|a| a.device_type != wgpu::DeviceType::Cpu),
                "hardware adapter requested".to_string(),
            ),
            Self::Fallback => (
                best_of(&|a| a.device_type == wgpu::DeviceType::Cpu),
                "CPU fallback adapter requested".to_string(),
            ),
            Self::Named(name) => {
                let needle = name.to_lowercase();
                (
                    best_of(&|a| a.name.to_lowercase().contains(&needle)),
                    format!("name contains `{name}`"),
                )
            }
        };
        match index {
            Some(i) => Ok((i, why)),
            None if adapters.is_empty() => Err(Error::NoAdapter {
                backends: "all enabled".into(),
            }),
            None => Err(Error::AdapterNotFound {
                wanted: self.to_string(),
                available: available(),
            }),
        }
    }
}

impl fmt::Display for AdapterChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Auto => write!(f, "the best adapter"),
            Self::Hardware => write!(f, "a hardware (non-CPU) adapter"),
            Self::Fallback => {
                write!(
                    f,
                    "a CPU fallback adapter (install Mesa's lavapipe: `apt-get install mesa-vulkan-drivers`)"
                )
            }
            Self::Named(n) => write!(f, "an adapter named like `{n}`"),
        }
    }
}

/// Higher is preferred.
pub fn device_type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    }
}

/// What `mmgcn info` shows of an adapter.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: wgpu::Backend,
    pub device_type: wgpu::DeviceType,
    pub driver: String,
    pub driver_info: String,
    /// The adapter's (smallest, largest) subgroup size.
    pub subgroup_sizes: (u32, u32),
}

impl AdapterSummary {
    pub fn of(info: &wgpu::AdapterInfo) -> Self {
        Self {
            name: info.name.clone(),
            backend: info.backend,
            device_type: info.device_type,
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            subgroup_sizes: (info.subgroup_min_size, info.subgroup_max_size),
        }
    }
}

impl fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({:?}, {:?})",
            self.name, self.backend, self.device_type
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(name: &str, t: wgpu::DeviceType) -> AdapterSummary {
        AdapterSummary {
            name: name.into(),
            backend: wgpu::Backend::Vulkan,
            device_type: t,
            driver: String::new(),
            driver_info: String::new(),
            subgroup_sizes: (8, 8),
        }
    }

    #[test]
    fn auto_prefers_discrete_then_integrated_then_cpu() {
        use wgpu::DeviceType::*;
        let list = [
            summary("llvmpipe", Cpu),
            summary("Intel UHD", IntegratedGpu),
            summary("RTX", DiscreteGpu),
        ];
        assert_eq!(AdapterChoice::Auto.pick(&list).unwrap().0, 2);
        assert_eq!(AdapterChoice::Auto.pick(&list[..2]).unwrap().0, 1);
        assert_eq!(AdapterChoice::Fallback.pick(&list).unwrap().0, 0);
        assert_eq!(AdapterChoice::parse("intel").pick(&list).unwrap().0, 1);
    }

    #[test]
    fn hardware_on_a_cpu_only_machine_names_what_exists() {
        let list = [summary(
            "llvmpipe (LLVM 15.0.6, 256 bits)",
            wgpu::DeviceType::Cpu,
        )];
        let err = AdapterChoice::Hardware.pick(&list).unwrap_err().to_string();
        assert!(
            err.contains("hardware") && err.contains("llvmpipe"),
            "{err}"
        );
        let err = AdapterChoice::Fallback.pick(&[]).unwrap_err().to_string();
        assert!(err.contains("mesa-vulkan-drivers"), "{err}");
    }

    #[test]
    fn parse_words_and_names() {
        assert_eq!(AdapterChoice::parse("GPU"), AdapterChoice::Hardware);
        assert_eq!(AdapterChoice::parse("fallback"), AdapterChoice::Fallback);
        assert_eq!(
            AdapterChoice::parse("RTX 4090"),
            AdapterChoice::Named("RTX 4090".into())
        );
    }
}
