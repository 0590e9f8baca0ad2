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
