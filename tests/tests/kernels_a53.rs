//! The NEON int8 kernels equal the scalar reference bit for bit ON THE TARGET: the firmware
//! binary `kernels-a53` (firmware-sim/src/bin/kernels_a53.rs) runs the kernels' conformance
//! suite (`slcf_core::kernels::conformance`, `docs/kernels.md`): every int8 entry point the
//! NEON `Kernels` set overrides, and the NEON GDP loop, on random shapes from a fixed seed and
//! at SLCF-T's layer shapes, in QEMU's Cortex-A53, each output compared with the reference's.
//!
//! On x86 the NEON code runs only as a lane emulation (`kernels_bitexact.rs`, the unit tests),
//! and its inline-assembly row loops not at all; `firmware_qemu.rs` checks whole SLCF-S frames,
//! i.e. only SLCF-S's layer shapes. This test closes that gap.
//!
//! Needs `qemu-system-aarch64` and the `aarch64-unknown-none` target; skips with a printed (and,
//! under `cargo xtask test`, summarised) reason when one is missing, unless `CI=true`, where that
//! is a failure (`cargo xtask test` installs both). The ELF is (re)built on every run: cargo makes that a no-op when it is up
//! to date, and a stale ELF would test old kernels.

use slcf_host::fw::qemu::{Target, A53_ALIGN_CONFIG};
use slcf_tests::kernel_suite;

#[test]
fn neon_kernels_equal_the_reference_on_the_a53() {
    // The firmware's own build (unaligned loads allowed: see `Target::build_args`).
    let _ = kernel_suite::run_and_check(
        Target::A53,
        "kernels-a53",
        "a53",
        &["--config", A53_ALIGN_CONFIG],
        &[
            "conv2d_i8",
            "conv3d_i8",
            "conv3d_i8_rows",
            "fusion1x1_i8",
            "add_upsampled_i8",
            "class_argmax_i8",
            "gdp_int8",
        ],
    );
}
