//! slcf-host: the desktop toolchain around `slcf-core`.
//!
//! SemanticKITTI I/O ([`kitti`]), the voxelizer and ground-truth builder ([`voxelize`], [`gt`]),
//! and the `slcf` command line ([`cli`]).
#![deny(missing_docs)]

pub mod cli;
pub mod gt;
pub mod kitti;
pub mod pictures;
pub mod report;
pub mod voxelize;
