//! Kernel uniform parameters as `#[repr(C)]` `Pod` structs: the trait that ties one to the
//! WGSL `struct Params` it mirrors, and the macro that declares one (the structs are beside
//! their wrappers, in `backend/gpu/params.rs`).

/// A kernel's uniform parameters: its fields (name, byte offset, Rust type) in order, and
/// the kernel files whose `struct Params` it mirrors.
pub(crate) trait KernelParams: bytemuck::Pod {
    const FIELDS: &'static [(&'static str, usize, &'static str)];
    #[allow(dead_code)] // read through PARAMS, by the test
    const FILES: &'static [&'static str];
}

/// One params struct as the test compares it with its WGSL: name, files, fields, size.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) struct ParamsLayout {
    pub(crate) name: &'static str,
    pub(crate) files: &'static [&'static str],
    pub(crate) fields: &'static [(&'static str, usize, &'static str)],
    pub(crate) size: usize,
}

/// Declares params structs, `Name ["dir/file", ...] { field: type, ... }` each, and the
/// module's `PARAMS` list of them all (what the test checks, so a struct declared here is
/// checked without being listed anywhere else).
macro_rules! kernel_params {
    ($($(#[$doc:meta])* $name:ident [$($file:literal),+ $(,)?] { $($field:ident: $ty:ty),* $(,)? })+) => {
        $(
            $(#[$doc])*
            #[repr(C)]
            #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
            pub(crate) struct $name {
                $(pub(crate) $field: $ty,)*
            }

            impl $crate::device::params::KernelParams for $name {
                const FIELDS: &'static [(&'static str, usize, &'static str)] = &[$((
                    stringify!($field),
                    std::mem::offset_of!($name, $field),
                    stringify!($ty),
                )),*];
                const FILES: &'static [&'static str] = &[$($file),+];
            }
        )+

        /// Every params struct this module declares.
        #[cfg_attr(not(test), allow(dead_code))]
        pub(crate) const PARAMS: &[$crate::device::params::ParamsLayout] = &[$(
            $crate::device::params::ParamsLayout {
                name: stringify!($name),
                files: &[$($file),+],
                fields: <$name as $crate::device::params::KernelParams>::FIELDS,
                size: std::mem::size_of::<$name>(),
            }
        ),+];
    };
}
pub(crate) use kernel_params;

/// A kernel's override constants, typed: flags as bools, sizes as u32s, values as f64s (WGSL
/// takes every override as an f64 from the host; this is where the conversion happens).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides(Vec<(&'static str, f64)>);

impl Overrides {
    pub fn new() -> Self {
        Self::default()
    }

    /// A `bool` override.
    pub fn flag(mut self, name: &'static str, on: bool) -> Self {
        self.0.push((name, on as u8 as f64));
        self
    }

    /// A `u32` override (a workgroup or tile size).
    pub fn size(mut self, name: &'static str, v: u32) -> Self {
        self.0.push((name, v as f64));
        self
    }

    /// An `f32` override, or a code a kernel switches on.
    pub fn value(mut self, name: &'static str, v: f64) -> Self {
        self.0.push((name, v));
        self
    }

    /// These and `more`.
    pub fn with(mut self, more: Overrides) -> Self {
        self.0.extend(more.0);
        self
    }

    pub fn as_slice(&self) -> &[(&'static str, f64)] {
        &self.0
    }
}
