//! slcf-host: the desktop toolchain around `slcf-core`.
//!
//! - data: [`kitti`] (every SemanticKITTI file of a sequence), [`frames`] (a real frame to
//!   engine inputs), [`voxelize`] (single-scan occupancy), [`gt`] (accumulated ground truth);
//! - models: [`model_io`] (`.slcf` files in and out, parsed once), [`weights`] (safetensors
//!   import / export), [`synth`] (random-weight models for tests), [`quantize`] (post-training
//!   int8), `train` (burn training and the float reference; feature `train`);
//! - running the engine: [`eval`] (accuracy against quantization), [`report`] and
//!   [`pictures`] (its report.md / report.json / PNGs), [`mod@bench`] (per-stage timing),
//!   [`threads`] (the two-thread kernel split), `float_kernels` (the SIMD f32 kernels of the
//!   float engines; feature `train`), [`demo`] (the shipped excerpt end to end),
//!   [`fw`] (the firmware in QEMU compared with the host engine);
//! - [`cli`]: the `slcf` command line, one submodule per subcommand.
//!
//! `unsafe` is denied crate-wide; only `train::fast` (the hand-written training kernels) allows
//! it, and each `unsafe` block states why it is sound (`clippy::undocumented_unsafe_blocks` is
//! denied in `Cargo.toml`).
#![deny(missing_docs)]
#![deny(unsafe_code)]

pub mod bench;
pub mod cli;
pub mod demo;
pub mod eval;
#[cfg(feature = "train")]
pub mod float_kernels;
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
