//! The QEMU runs of the kernels' conformance suite (`kernels-a53`, `kernels-m7`): building the
//! firmware binary, running it in the emulator and reading its `kernel NAME: C cases, M
//! mismatches` lines (`slcf_core::kernels::conformance`). Shared by `tests/kernels_a53.rs` and
//! `tests/kernels_m7.rs`.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use slcf_host::fw::qemu::{self, Target};

/// The cargo target folder (`$CARGO_TARGET_DIR`, else the workspace's `target`).
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| qemu::workspace_root().join("target"))
}

/// True when rustc has the core library of the target `triple`.
pub fn target_installed(triple: &str) -> bool {
    let rustc = std::env::var_os("RUSTC").unwrap_or_else(|| "rustc".into());
    let Ok(out) = Command::new(rustc).args(["--print", "sysroot"]).output() else {
        return false;
    };
    let sysroot = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    sysroot
        .join("lib/rustlib")
        .join(triple)
        .join("lib")
        .is_dir()
}

/// `(family, cases, mismatches)` of every `kernel NAME: C cases, M mismatches` line.
pub fn tallies(log: &str) -> Vec<(String, u64, u64)> {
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

/// Builds the firmware binary `bin` (cargo feature `feature`, `extra` cargo arguments) for
/// `t`, runs it in QEMU and checks its report: every kernel of `kernels` has cases, no family
/// is empty or has a mismatch, at least 15 families ran, the summary line is there and the
/// exit status is 0. Returns the console output, or `None` after a printed skip when QEMU or
/// the target is missing (a failure under `CI=true`).
pub fn run_and_check(
    t: Target,
    bin: &str,
    feature: &str,
    extra: &[&str],
    kernels: &[&str],
) -> Option<String> {
    let triple = t.triple();
    if !qemu::available(t) {
        crate::skip(&format!("{} not installed", t.qemu()));
        return None;
    }
    if !target_installed(triple) {
        crate::skip(&format!(
            "the {triple} target is not installed (rustup target add)"
        ));
        return None;
    }
    let t0 = Instant::now();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(&cargo)
        .args([
            "build",
            "-p",
            "slcf-firmware",
            "--bin",
            bin,
            "--features",
            feature,
        ])
        .args(["--target", triple, "--release"])
        .args(extra)
        .current_dir(qemu::workspace_root())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building {bin} failed: {status}");
    let build_s = t0.elapsed().as_secs_f64();
    let elf = target_dir().join(triple).join("release").join(bin);
    // The emulator's work folder (its log, the semihosting files) under target/.
    let dir = target_dir().join("qemu-runs").join(bin);
    std::fs::create_dir_all(&dir).expect("the work folder is writable");
    let run = qemu::run(t, &elf, &dir, Duration::from_secs(300)).expect("QEMU runs");
    eprintln!("{}", run.output.trim());
    eprintln!(
        "{bin}: build {build_s:.1} s, QEMU {:.1} s, exit {:?}",
        run.wall_s, run.status
    );
    let tl = tallies(&run.output);
    for kernel in kernels {
        let n: u64 = tl
            .iter()
            .filter(|(f, _, _)| f == kernel || f.starts_with(&format!("{kernel} (")))
            .map(|&(_, c, _)| c)
            .sum();
        assert!(n > 0, "no cases of {kernel} in:\n{}", run.output);
    }
    for (family, cases, bad) in &tl {
        assert!(*cases > 0, "{family}: no cases");
        assert_eq!(
            *bad, 0,
            "{family}: {bad} of {cases} cases differ from the reference"
        );
    }
    assert!(tl.len() >= 15, "only {} kernel families reported", tl.len());
    assert_eq!(run.status, Some(0), "{bin} failed:\n{}", run.output);
    assert!(
        run.output.contains("cases bit-exact"),
        "no summary line:\n{}",
        run.output
    );
    Some(run.output)
}
