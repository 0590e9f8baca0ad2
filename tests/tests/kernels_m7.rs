//! The Cortex-M7 DSP int8 kernels equal the scalar reference bit for bit ON THE TARGET: the
//! firmware binary `kernels-m7` (firmware-sim/src/bin/kernels_m7.rs) runs the kernels'
//! conformance suite (`slcf_core::kernels::conformance`, `docs/kernels.md`) on every int8 entry
//! point the M7 `Kernels` set overrides, on random shapes from a fixed seed and at SLCF-T's
//! layer shapes, in QEMU's Cortex-M7 with the real `SMLAD` instructions; then it runs the
//! deliberately broken variant (`kernels::m7::M7_BROKEN`) and must see it fail.
//!
//! On x86 the M7 kernels run through an exact emulation of the DSP operations (the unit test
//! `m7_emulation_conforms_and_the_broken_variant_fails`); this test closes the gap to the
//! instructions themselves.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target; skips with a printed reason
//! when one is missing, unless `CI=true`, where that is a failure. The ELF is (re)built on every
//! run (a no-op when up to date).

use slcf_host::fw::qemu::Target;
use slcf_tests::kernel_suite;

#[test]
fn m7_dsp_kernels_equal_the_reference_on_the_m7_and_a_broken_one_fails() {
    let Some(out) = kernel_suite::run_and_check(
        Target::M7,
        "kernels-m7",
        "m7",
        &[],
        &[
            "conv2d_i8",
            "conv3d_i8",
            "conv3d_i8_rows",
            "fusion1x1_i8",
            "add_upsampled_i8",
            "class_argmax_i8",
            "minmax_u16",
        ],
    ) else {
        return;
    };
    let broken = out
        .lines()
        .find(|l| l.contains("broken variant:"))
        .unwrap_or_else(|| panic!("no broken-variant line:\n{out}"));
    assert!(broken.ends_with("(caught)"), "{broken}");
    let bad: u64 = broken
        .split("broken variant: ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(bad > 0, "the broken variant had no mismatches: {broken}");
}
