//! The macro that turns the op list in [`crate::backend`] into its two traits: for each op,
//! a required `*_impl` method on [`BackendImpl`](crate::backend::BackendImpl) (what an
//! executor writes) and a checked method on [`Backend`](crate::backend::Backend) (what a
//! model calls). `Backend` has one blanket implementation for every `BackendImpl`, so no
//! executor can override a checked method or skip its shape rule: a second implementation
//! would not compile.

/// `declare_ops! { impl trait { .. } checked trait { .. } ops { fn name / name_impl(args)
/// -> Out = |b| rule; .. } }`: `rule` sees the arguments and `b` (the executor) and gives the
/// output shape (`Out`) or the error every executor returns.
macro_rules! declare_ops {
    (
        $(#[$impl_meta:meta])*
        pub trait $Impl:ident { $($impl_items:tt)* }
        $(#[$checked_meta:meta])*
        pub trait $Checked:ident { $($checked_items:tt)* }
        ops {
            $(
                $(#[$op_meta:meta])*
                fn $op:ident / $op_impl:ident ( $($arg:ident : $ty:ty),* $(,)? ) -> $out:ty
                    = |$b:ident| $rule:expr;
            )*
        }
    ) => {
        $(#[$impl_meta])*
        pub trait $Impl: Send + Sync + Clone + std::fmt::Debug + 'static {
            $($impl_items)*
            $(
                #[doc = concat!(
                    "[`", stringify!($Checked), "::", stringify!($op),
                    "`] past its shape rule, `out` the output shape the rule gave."
                )]
                #[allow(clippy::too_many_arguments)]
                fn $op_impl(&self, out: $out, $($arg: $ty),*) -> Result<Self::Tensor>;
            )*
        }

        $(#[$checked_meta])*
        pub trait $Checked: $Impl {
            $($checked_items)*
            $(
                $(#[$op_meta])*
                #[allow(clippy::too_many_arguments)]
                fn $op(&self, $($arg: $ty),*) -> Result<Self::Tensor> {
                    let out: $out = {
                        let $b = self;
                        $rule
                    }?;
                    self.$op_impl(out, $($arg),*)
                }
            )*
        }

        impl<E: $Impl> $Checked for E {}

        /// Every op's name, in the order the op list declares them.
        pub const OP_NAMES: &[&str] = &[$(stringify!($op)),*];
    };
}
