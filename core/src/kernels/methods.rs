//! The method signatures of [`super::Kernels`], written once: [`crate::kernel_methods`] takes
//! each method as `fn name(&self, arg, ...) { body }` (the argument names only) and writes its
//! full signature, so the trait's defaults and every implementation (the NEON and x86 kernels
//! here, the threaded kernels of the host) read the same types from one place.

/// Writes [`Kernels`](crate::kernels::Kernels) methods from their names, argument names and
/// bodies: `fn conv2d_i8(&self, shape, input, p, out) { ... }` becomes the method with the
/// trait's types (attributes and doc comments carry over). The argument names are the caller's,
/// so the body uses them as written; their order and meaning are those of the trait method.
#[doc(hidden)]
#[macro_export]
macro_rules! kernel_methods {
    () => {};
    ($(#[$m:meta])* fn conv2d_f32(&$s:ident, $shape:ident, $x:ident, $p:ident, $out:ident)
        $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn conv2d_f32(
            &$s,
            $shape: &$crate::kernels::Conv2dShape,
            $x: &[f32],
            $p: &$crate::kernels::ConvF32<'_>,
            $out: &mut [f32],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn conv3d_f32(&$s:ident, $shape:ident, $x:ident, $p:ident, $out:ident)
        $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn conv3d_f32(
            &$s,
            $shape: &$crate::kernels::Conv3dShape,
            $x: &[f32],
            $p: &$crate::kernels::ConvF32<'_>,
            $out: &mut [f32],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn fusion1x1_f32(&$s:ident, $shape:ident, $a:ident, $b:ident, $p:ident,
        $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn fusion1x1_f32(
            &$s,
            $shape: &$crate::kernels::FusionShape,
            $a: &[f32],
            $b: $crate::kernels::FusionInput<'_, f32>,
            $p: &$crate::kernels::ConvF32<'_>,
            $out: &mut [f32],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn add_upsampled_f32(&$s:ident, $c:ident, $fine:ident, $acc:ident,
        $src:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn add_upsampled_f32(
            &$s,
            $c: usize,
            $fine: $crate::config::Dims3,
            $acc: &mut [f32],
            $src: &[f32],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn class_argmax_f32(&$s:ident, $shape:ident, $x:ident, $p:ident,
        $labels:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn class_argmax_f32(
            &$s,
            $shape: &$crate::kernels::PointwiseShape,
            $x: &[f32],
            $p: &$crate::kernels::ConvF32<'_>,
            $labels: &mut [u8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn conv2d_i8(&$s:ident, $shape:ident, $x:ident, $p:ident, $out:ident)
        $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn conv2d_i8(
            &$s,
            $shape: &$crate::kernels::Conv2dShape,
            $x: &[i8],
            $p: &$crate::kernels::ConvI8<'_>,
            $out: &mut [i8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn conv3d_i8(&$s:ident, $shape:ident, $x:ident, $p:ident, $out:ident)
        $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn conv3d_i8(
            &$s,
            $shape: &$crate::kernels::Conv3dShape,
            $x: &[i8],
            $p: &$crate::kernels::ConvI8<'_>,
            $out: &mut [i8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn conv3d_i8_rows(&$s:ident, $shape:ident, $x:ident, $p:ident,
        $rows:ident, $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn conv3d_i8_rows(
            &$s,
            $shape: &$crate::kernels::Conv3dShape,
            $x: &[i8],
            $p: &$crate::kernels::ConvI8<'_>,
            $rows: &$crate::kernels::RowWindow,
            $out: &mut [i8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn fusion1x1_i8(&$s:ident, $shape:ident, $a:ident, $b:ident, $p:ident,
        $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn fusion1x1_i8(
            &$s,
            $shape: &$crate::kernels::FusionShape,
            $a: &[i8],
            $b: $crate::kernels::FusionInput<'_, i8>,
            $p: &$crate::kernels::ConvI8<'_>,
            $out: &mut [i8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn add_upsampled_i8(&$s:ident, $c:ident, $fine:ident, $acc:ident,
        $src:ident, $q:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn add_upsampled_i8(
            &$s,
            $c: usize,
            $fine: $crate::config::Dims3,
            $acc: &mut [i8],
            $src: &[i8],
            $q: &$crate::kernels::AddQuant,
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn class_argmax_i8(&$s:ident, $shape:ident, $x:ident, $p:ident,
        $labels:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn class_argmax_i8(
            &$s,
            $shape: &$crate::kernels::PointwiseShape,
            $x: &[i8],
            $p: &$crate::kernels::ConvI8<'_>,
            $labels: &mut [u8],
        ) -> ::core::result::Result<(), $crate::kernels::KernelError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn gdp_int8(&$s:ident, $cfg:ident, $q:ident, $lat:ident, $depth:ident,
        $vox_pix:ident, $vox_depth:ident, $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        fn gdp_int8(
            &$s,
            $cfg: &$crate::config::Config,
            $q: &$crate::gdp::GdpQuant<'_>,
            $lat: [&[i8]; 3],
            $depth: &[u16],
            $vox_pix: &[u32],
            $vox_depth: &[u16],
            $out: &mut [i8],
        ) -> ::core::result::Result<(), $crate::gdp::GdpError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn gdp_f32(&$s:ident, $cfg:ident, $lat:ident, $depth:ident,
        $vox_pix:ident, $vox_depth:ident, $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn gdp_f32(
            &$s,
            $cfg: &$crate::config::Config,
            $lat: [&[f32]; 3],
            $depth: &[u16],
            $vox_pix: &[u32],
            $vox_depth: &[u16],
            $out: &mut [f32],
        ) -> ::core::result::Result<(), $crate::gdp::GdpError> $body
        $crate::kernel_methods!($($rest)*);
    };
    ($(#[$m:meta])* fn warp_map(&$s:ident, $x:ident, $out:ident) $body:block $($rest:tt)*) => {
        $(#[$m])*
        fn warp_map(
            &$s,
            $x: &$crate::warp::WarpXform,
            $out: &mut [u32],
        ) -> ::core::result::Result<usize, $crate::warp::WarpError> $body
        $crate::kernel_methods!($($rest)*);
    };
}
