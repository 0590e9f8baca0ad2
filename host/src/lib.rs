//! slcf-host: the desktop toolchain around `slcf-core`.
//!
//! SemanticKITTI I/O ([`kitti`]), the voxelizer and ground-truth builder ([`voxelize`], [`gt`]),
//! and the `slcf` command line ([`cli`]).
#![deny(missing_docs)]

pub mod bench;
pub mod cli;
pub mod demo;
pub mod eval;
pub mod frames;
pub mod fw;
pub mod gt;
pub mod kitti;
pub mod model_io;
pub mod pictures;
pub mod quantize;
pub mod report;
pub mod synth;
pub mod threads;
/// Training with burn, the float reference and `.slcf` export (`train` feature, default on).
#[cfg(feature = "train")]
pub mod train;
pub mod voxelize;
pub mod weights;
