//! Shared helpers of the workspace integration tests (dataset discovery, temporary folders).
#![deny(missing_docs)]

use std::path::PathBuf;

/// The kitti-mini root: `$SLCF_KITTI_ROOT`, else `../shared/kitti-mini` beside the workspace.
///
/// Returns `None` (after printing why) when absent, so a test can skip; under `CI=true`
/// absence is a failure and this panics with the reason.
pub fn kitti_root() -> Option<PathBuf> {
    let p = match std::env::var_os("SLCF_KITTI_ROOT") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/kitti-mini"),
    };
    if p.join("dataset/sequences").is_dir() {
        return Some(p);
    }
    let why = format!(
        "kitti-mini not found at {} (set SLCF_KITTI_ROOT)",
        p.display()
    );
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("{why}; CI=true requires it");
    }
    eprintln!("skipping: {why}");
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
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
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
