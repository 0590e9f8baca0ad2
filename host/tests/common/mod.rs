//! Helpers shared by the host's integration tests (each test file is its own crate and
//! includes this module with `mod common;`).

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// `../shared/kitti-mini` (or `SLCF_KITTI_ROOT`); when absent: `None` with a printed reason
/// and a line `GROUP<TAB>REASON` in `$SLCF_SKIP_LOG` (the skip log of `cargo xtask test`, in
/// the format of `slcf_tests::log_skip`, which this crate cannot depend on) — or a failure
/// under `CI=true`.
pub fn kitti_root(group: &str) -> Option<PathBuf> {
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
    if let Some(log) = std::env::var_os("SLCF_SKIP_LOG") {
        use std::io::Write;
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .and_then(|mut f| f.write_all(format!("{group}\t{why}\n").as_bytes()));
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{why}; CI=true requires it"
    );
    eprintln!("skipping: {why}");
    None
}

/// A fresh directory under the target's temporary folder, removed on drop (no `tempfile`:
/// the host's dev-dependencies would change burn's feature set and force a rebuild of it).
pub struct Tmp(PathBuf);

impl Tmp {
    /// A new empty directory named after `prefix`, the process and a counter.
    pub fn new(prefix: &str) -> Tmp {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let p = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!(
            "{prefix}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Tmp(p)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Tmp {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
