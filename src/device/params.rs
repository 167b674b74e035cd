//! Kernel uniform parameters as `#[repr(C)]` `Pod` structs: the trait that ties one to the
//! WGSL `struct Params` it mirrors, and the macro that declares one (the structs are beside
//! their wrappers, in `backend/gpu/params.rs`).

/// A kernel's uniform parameters: its fields' names in order, and the kernel files whose
/// `struct Params` it mirrors.
pub(crate) trait KernelParams: bytemuck::Pod {
    const FIELDS: &'static [(&'static str, usize)];
    #[cfg_attr(not(test), allow(dead_code))]
    const FILES: &'static [&'static str];
}

/// Declares a params struct: `Name ["dir/file", ...] { field: type, ... }`.
macro_rules! kernel_params {
    ($(#[$doc:meta])* $name:ident [$($file:literal),+ $(,)?] { $($field:ident: $ty:ty),* $(,)? }) => {
        $(#[$doc])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
        pub(crate) struct $name {
            $(pub(crate) $field: $ty,)*
        }

        impl KernelParams for $name {
            const FIELDS: &'static [(&'static str, usize)] =
                &[$((stringify!($field), std::mem::offset_of!($name, $field))),*];
            const FILES: &'static [&'static str] = &[$($file),+];
        }
    };
}
pub(crate) use kernel_params;
