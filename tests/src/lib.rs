//! Shared helpers of the workspace integration tests (dataset discovery, skips, shipped models,
//! a seeded generator).
#![deny(missing_docs)]

use std::path::PathBuf;

pub mod kernel_suite;

/// The environment variable naming the skip log: when set (by `cargo xtask test`), every skip
/// appends one line `GROUP<TAB>REASON` to that file, and xtask prints them as one summary line.
pub const SKIP_LOG_ENV: &str = "SLCF_SKIP_LOG";

/// The test group of the running test binary: its target name (`firmware_qemu` for
/// `tests/firmware_qemu.rs`), i.e. the executable's name without cargo's `-<hash>` suffix.
pub fn test_group() -> String {
    let exe = std::env::current_exe().ok();
    let stem = exe
        .as_deref()
        .and_then(|p| p.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "unknown".to_string());
    match stem.rsplit_once('-') {
        Some((name, hash)) if !hash.is_empty() && hash.chars().all(|c| c.is_ascii_hexdigit()) => {
            name.to_string()
        }
        _ => stem,
    }
}

/// Appends `GROUP<TAB>REASON` to the skip log (`$SLCF_SKIP_LOG`), when one is set.
pub fn log_skip(group: &str, why: &str) {
    use std::io::Write;
    let Some(path) = std::env::var_os(SKIP_LOG_ENV) else {
        return;
    };
    let line = format!("{group}\t{}\n", why.replace(['\t', '\n'], " "));
    // One `write` of one short line with O_APPEND: lines of parallel tests do not interleave.
    let res = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    if let Err(e) = res {
        eprintln!(
            "cannot append to {}: {e}",
            std::path::Path::new(&path).display()
        );
    }
}

/// Skips the calling test for `why`: logs it (see [`log_skip`]; the group is [`test_group`])
/// and prints `skipping: WHY`; under `CI=true` a skip is a failure and this panics with the
/// reason instead (after logging it). The caller returns after it.
pub fn skip(why: &str) {
    log_skip(&test_group(), why);
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{why}; CI=true requires it (`cargo xtask test` installs what it can)");
    }
    eprintln!("skipping: {why}");
}

/// The kitti-mini root: `$SLCF_KITTI_ROOT`, else `../shared/kitti-mini` beside the workspace.
///
/// Returns `None` (after [`skip`]: printed and logged) when absent, so a test can skip; under
/// `CI=true` absence is a failure and this panics with the reason.
pub fn kitti_root() -> Option<PathBuf> {
    let p = match std::env::var_os("SLCF_KITTI_ROOT") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/kitti-mini"),
    };
    if p.join("dataset/sequences").is_dir() {
        return Some(p);
    }
    skip(&format!(
        "kitti-mini not found at {} (set SLCF_KITTI_ROOT)",
        p.display()
    ));
    None
}

/// The path of a model file shipped in the repository's `models/` folder (e.g.
/// `"slcf-s.f32.slcf"`).
pub fn shipped_model(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(file)
}

/// SplitMix64 (Steele et al. 2014): a tiny seeded generator, identical on every platform, for
/// reproducible random shapes, bytes and fault schedules in the integration tests.
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        slcf_core::kernels::conformance::splitmix64(&mut self.0)
    }

    /// Uniform-ish in `0..n` (modulo bias is irrelevant for tests); `n = 0` counts as 1.
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }

    /// In `lo..=hi` (`lo <= hi`).
    pub fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as i64
    }

    /// `n` random bytes as i8.
    pub fn i8s(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.next_u64() as i8).collect()
    }
}
