//! slcf-host: the desktop toolchain around `slcf-core`.
//!
//! - data: [`kitti`] (every SemanticKITTI file of a sequence), [`frames`] (a real frame to
//!   engine inputs), [`voxelize`] (single-scan occupancy), [`gt`] (accumulated ground truth);
//! - models: [`model_io`] (`.slcf` files in and out, parsed once), [`weights`] (safetensors
//!   import / export), [`synth`] (random-weight models for tests), [`quantize`] (post-training
//!   int8), `train` (burn training and the float reference; feature `train`);
//! - running the engine: [`eval`] (accuracy against quantization), [`report`] and
//!   [`pictures`] (its report.md / report.json / PNGs), [`bench`] (per-stage timing),
//!   [`threads`] (the two-thread kernel split), [`demo`] (the shipped excerpt end to end),
//!   [`fw`] (the firmware in QEMU compared with the host engine);
//! - [`cli`]: the `slcf` command line, one submodule per subcommand.
//!
//! Only `train::fast` (the hand-written training kernels) may use `unsafe`; every other module
//! forbids it, and each `unsafe` block states why it is sound
//! (`clippy::undocumented_unsafe_blocks` is denied in `Cargo.toml`).
#![deny(missing_docs)]
#![deny(unsafe_code)]

#[forbid(unsafe_code)]
pub mod bench;
#[forbid(unsafe_code)]
pub mod cli;
#[forbid(unsafe_code)]
pub mod demo;
#[forbid(unsafe_code)]
pub mod eval;
#[forbid(unsafe_code)]
pub mod frames;
#[forbid(unsafe_code)]
pub mod fw;
#[forbid(unsafe_code)]
pub mod gt;
#[forbid(unsafe_code)]
pub mod kitti;
#[forbid(unsafe_code)]
pub mod model_io;
#[forbid(unsafe_code)]
pub mod pictures;
#[forbid(unsafe_code)]
pub mod quantize;
#[forbid(unsafe_code)]
pub mod report;
#[forbid(unsafe_code)]
pub mod synth;
#[forbid(unsafe_code)]
pub mod threads;
/// Training with burn, the float reference and `.slcf` export (`train` feature, default on).
#[cfg(feature = "train")]
pub mod train;
#[forbid(unsafe_code)]
pub mod voxelize;
#[forbid(unsafe_code)]
pub mod weights;
