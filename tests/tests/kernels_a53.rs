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

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use slcf_host::fw::qemu::{self, Target, A53_ALIGN_CONFIG};

const TRIPLE: &str = "aarch64-unknown-none";
const BIN: &str = "kernels-a53";

fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| qemu::workspace_root().join("target"))
}

/// True when rustc has the standard library of the bare-metal aarch64 target.
fn target_installed() -> bool {
    let rustc = std::env::var_os("RUSTC").unwrap_or_else(|| "rustc".into());
    let Ok(out) = Command::new(rustc).args(["--print", "sysroot"]).output() else {
        return false;
    };
    let sysroot = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    sysroot
        .join("lib/rustlib")
        .join(TRIPLE)
        .join("lib")
        .is_dir()
}

/// `(family, cases, mismatches)` of every `kernel NAME: C cases, M mismatches` line.
fn tallies(log: &str) -> Vec<(String, u64, u64)> {
    log.lines()
        .filter_map(|l| {
            let rest = l.trim().strip_prefix("kernel ")?;
            let (name, counts) = rest.rsplit_once(": ")?;
            let (cases, bad) = counts.split_once(" cases, ")?;
            let bad = bad.strip_suffix(" mismatches")?;
            Some((name.to_string(), cases.parse().ok()?, bad.parse().ok()?))
        })
        .collect()
}

#[test]
fn neon_kernels_equal_the_reference_on_the_a53() {
    if !qemu::available(Target::A53) {
        slcf_tests::skip("qemu-system-aarch64 not installed");
        return;
    }
    if !target_installed() {
        slcf_tests::skip("the aarch64-unknown-none target is not installed (rustup target add)");
        return;
    }
    let t0 = Instant::now();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    // The firmware's own build (unaligned loads allowed: see `Target::build_args`).
    let status = Command::new(&cargo)
        .args([
            "build",
            "-p",
            "slcf-firmware",
            "--bin",
            BIN,
            "--features",
            "a53",
            "--target",
            TRIPLE,
            "--release",
            "--config",
            A53_ALIGN_CONFIG,
        ])
        .current_dir(qemu::workspace_root())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building {BIN} failed: {status}");
    let build_s = t0.elapsed().as_secs_f64();
    let elf = target_dir().join(TRIPLE).join("release").join(BIN);
    let dir = tempfile::tempdir().unwrap();
    let run = qemu::run(Target::A53, &elf, dir.path(), Duration::from_secs(300)).unwrap();
    eprintln!("{}", run.output.trim());
    eprintln!(
        "{BIN}: build {build_s:.1} s, QEMU {:.1} s, exit {:?}",
        run.wall_s, run.status
    );
    let t = tallies(&run.output);
    for kernel in [
        "conv2d_i8",
        "conv3d_i8",
        "conv3d_i8_rows",
        "fusion1x1_i8",
        "add_upsampled_i8",
        "class_argmax_i8",
        "gdp_int8",
    ] {
        let n: u64 = t
            .iter()
            .filter(|(f, _, _)| f == kernel || f.starts_with(&format!("{kernel} (")))
            .map(|&(_, c, _)| c)
            .sum();
        assert!(n > 0, "no cases of {kernel} in:\n{}", run.output);
    }
    for (family, cases, bad) in &t {
        assert!(*cases > 0, "{family}: no cases");
        assert_eq!(
            *bad, 0,
            "{family}: {bad} of {cases} cases differ from the reference"
        );
    }
    assert!(t.len() >= 15, "only {} kernel families reported", t.len());
    assert_eq!(run.status, Some(0), "{BIN} failed:\n{}", run.output);
    assert!(
        run.output.contains("cases bit-exact"),
        "no summary line:\n{}",
        run.output
    );
}
