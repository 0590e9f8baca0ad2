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

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use slcf_host::fw::qemu::{self, Target};

const TRIPLE: &str = "thumbv7em-none-eabihf";
const BIN: &str = "kernels-m7";

fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| qemu::workspace_root().join("target"))
}

/// True when rustc has the core library of the Cortex-M7 target.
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
fn m7_dsp_kernels_equal_the_reference_on_the_m7_and_a_broken_one_fails() {
    if !qemu::available(Target::M7) {
        slcf_tests::skip("qemu-system-arm not installed");
        return;
    }
    if !target_installed() {
        slcf_tests::skip("the thumbv7em-none-eabihf target is not installed (rustup target add)");
        return;
    }
    let t0 = Instant::now();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(&cargo)
        .args([
            "build",
            "-p",
            "slcf-firmware",
            "--bin",
            BIN,
            "--features",
            "m7",
            "--target",
            TRIPLE,
            "--release",
        ])
        .current_dir(qemu::workspace_root())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building {BIN} failed: {status}");
    let build_s = t0.elapsed().as_secs_f64();
    let elf = target_dir().join(TRIPLE).join("release").join(BIN);
    let dir = tempfile::tempdir().unwrap();
    let run = qemu::run(Target::M7, &elf, dir.path(), Duration::from_secs(300)).unwrap();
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
    let broken = run
        .output
        .lines()
        .find(|l| l.contains("broken variant:"))
        .unwrap_or_else(|| panic!("no broken-variant line:\n{}", run.output));
    assert!(broken.ends_with("(caught)"), "{broken}");
    let bad: u64 = broken
        .split("broken variant: ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(bad > 0, "the broken variant had no mismatches: {broken}");
}
