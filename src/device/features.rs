//! What an adapter's features allow: f16 storage, and the coop families' f16 staging.

use super::adapter::AdapterSummary;
use super::family::KernelFamily;
use super::precision::Precision;
use crate::error::{Error, Result};

/// An error unless an adapter of `features` can store `precision` (f16 needs SHADER_F16).
pub(super) fn check_precision(
    precision: Precision,
    features: wgpu::Features,
    adapter: &AdapterSummary,
) -> Result<()> {
    if precision == Precision::F16 && !features.contains(wgpu::Features::SHADER_F16) {
        return Err(Error::Invalid {
            what: "precision f16".into(),
            message: format!(
                "expected an adapter with the SHADER_F16 feature; {} ({:?}) lacks it \
                 (`mmgcn info` lists each adapter's features); use f32 storage on it",
                adapter.name, adapter.backend
            ),
        });
    }
    Ok(())
}

/// The coop families stage their operands in f16 workgroup memory: an adapter without
/// `SHADER_F16` is an error naming it.
pub(super) fn check_coop_f16(
    family: KernelFamily,
    features: wgpu::Features,
    adapter: &AdapterSummary,
) -> Result<()> {
    let coop = matches!(family, KernelFamily::Coop | KernelFamily::CoopEmulated);
    if coop && !features.contains(wgpu::Features::SHADER_F16) {
        return Err(Error::Invalid {
            what: format!("kernel family {family}"),
            message: format!(
                "expected an adapter with the SHADER_F16 feature (the family stages its \
                 operands in f16); {} ({:?}) lacks it",
                adapter.name, adapter.backend
            ),
        });
    }
    Ok(())
}
