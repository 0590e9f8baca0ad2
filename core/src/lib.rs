//! slcf-core: a `no_std`, heap-free engine for SLCF-Net-style semantic scene completion.
//!
//! Everything here writes into caller-provided slices and reports wrong sizes as typed errors;
//! nothing allocates and nothing reachable from input panics. See `DESIGN.md` (shared) for the
//! conventions. Layering, bottom up:
//!
//! - [`config`]: the network configuration and its layer list (the contract for all crates);
//! - geometry: [`grid`], [`bits`], [`pose`], [`camera`], [`fov`], [`sparse_depth`], [`warp`];
//! - labels: [`classes`];
//! - numerics: [`kernels`] (reference + optimized), [`depth_prior`], [`gdp`];
//! - evaluation: [`metrics`] (confusion matrices, IoU/mIoU, consistency);
//! - the engine: [`model`] (file format), [`plan`] (arena), [`graph`] (the recurrent network).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]

pub mod bits;
pub mod camera;
pub mod classes;
pub mod config;
pub mod depth_prior;
pub mod fov;
pub mod gdp;
pub mod graph;
pub mod grid;
pub mod kernels;
pub mod metrics;
pub mod model;
pub mod plan;
pub mod pose;
pub mod sparse_depth;
pub mod warp;

/// Test-only: skips the calling test for `why`, printing `skipping: WHY` and appending
/// `slcf_core<TAB>WHY` to `$SLCF_SKIP_LOG` when set (the skip log that `cargo xtask test`
/// summarises; the same format as `slcf_tests::log_skip`). The caller returns after it.
#[cfg(test)]
pub(crate) fn test_skip(why: &str) {
    use std::io::Write;
    std::eprintln!("skipping: {why}");
    if let Some(log) = std::env::var_os("SLCF_SKIP_LOG") {
        let line = std::format!("slcf_core\t{why}\n");
        let _ = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .and_then(|mut f| f.write_all(line.as_bytes()));
    }
}
