//! slcf firmware application: the frame loop over a byte link, shared by the host simulator and
//! the cross builds (Cortex-A53 on QEMU `virt`, Cortex-M7 on QEMU `mps2-an500`).
//!
//! Data flow of one frame: the host sends a COBS-framed [`wire`] message (a small postcard
//! header, then the image and depth as raw little-endian arrays, then a CRC32); [`rx`] decodes it
//! straight into caller-provided static buffers (no heap, no whole-message buffer); [`app`]
//! validates every field, raises the busy pin, runs the [`infer::Inference`] and answers with
//! [`tx`] (labels run-length encoded, their CRC32, the instruction/cycle count, memory
//! high-water marks) or with an error message. A bad frame never stops the loop and never
//! touches the recurrent state; only a frame with `seq_start` resets it.
//!
//! Builds: the library is `no_std` without alloc; feature `std` adds the in-process simulator
//! (`sim`) and the host-side codec (`codec`); feature `defmt` routes the log macros to
//! defmt; on `target_os = "none"` the `platform` module provides semihosting and the defmt
//! logger used by the `fw-a53` / `fw-m7` binaries.
//!
//! `unsafe` is denied crate-wide and allowed only where the hardware or a static buffer needs
//! it: [`region`] (the statically allocated buffers handed out once) and `platform`
//! (semihosting, the defmt logger, stack painting); each `unsafe` block states why it is sound
//! (`clippy::undocumented_unsafe_blocks` is denied in `Cargo.toml`).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
#![deny(unsafe_code)]

#[macro_use]
mod log;

pub mod app;
pub mod clock;
pub mod cobs;
pub mod infer;
#[allow(unsafe_code)]
pub mod region;
pub mod rle;
pub mod rx;
pub mod tx;
pub mod wire;

#[cfg(feature = "std")]
pub mod codec;
#[cfg(feature = "std")]
pub mod sim;

#[cfg(target_os = "none")]
#[allow(unsafe_code)]
pub mod platform;
