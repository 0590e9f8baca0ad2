//! Training of SLCF networks with burn, the float reference, and export to `.slcf`.
//!
//! - [`net`](crate::train::net): the network as a burn module (layer names and layouts of `slcf_core::config`);
//! - [`frame`](crate::train::frame): prepared frames (cached on disk) and their conversion to tensors, augmentation;
//! - [`prepare`](crate::train::prepare): building prepared frames from a SemanticKITTI root (crop, sparse depth, depth
//!   prior, voxel-pixel table, ground truth at L1 and 1:1), warp maps of consecutive frames;
//! - [`loss`](crate::train::loss): weighted cross-entropy with ignore 255, MonoScene's sem/geo scal losses, the
//!   inter-frame consistency loss;
//! - [`eval`](crate::train::eval): IoU / mIoU in the FoV and on the full grid;
//! - [`options`](crate::train::options): the options of a run and their checks;
//! - [`schedule`](crate::train::schedule): learning rate, pair order, RNG and burn-in length per step;
//! - [`step`](crate::train::step): one step's forward of the pair and its losses;
//! - [`validate`](crate::train::validate): running a sequence, scores, baselines, empty-bias calibration;
//! - [`qat`](crate::train::qat): fake-quant ranges and agreement for quantization-aware training;
//! - [`ckpt`](crate::train::ckpt): exact-resume checkpoints and the run log;
//! - [`run`](crate::train::run): the training loop (two consecutive frames per step, backprop through both,
//!   AdamW with step decay, validation every N steps, checkpoints, curve);
//! - [`reference`](crate::train::reference): the float reference forward on a sequence;
//! - [`export`](crate::train::export): `.slcf` f32 / f16 files, and loading them back into burn;
//! - [`fake_quant`](crate::train::fake_quant): the int8 engine's rounding simulated in the float forward, for
//!   quantization-aware training (`slcf train --qat`);
//! - [`plot`](crate::train::plot): the loss / mIoU curve PNG.
//!
//! Backend: burn 0.22.1's pure-Rust `flex` CPU backend (with autodiff for training); with the
//! `gpu` cargo feature, `--gpu` selects burn's CUDA backend instead.

pub mod ckpt;
pub mod error;
pub mod eval;
pub mod export;
pub mod fake_quant;
// The hand-written training kernels: the one place of this crate allowed `unsafe`.
#[allow(unsafe_code)]
pub mod fast;
pub mod frame;
pub mod ground_truth;
pub mod loss;
pub mod net;
pub mod options;
pub mod plot;
pub mod prepare;
pub mod qat;
pub mod reference;
pub mod run;
pub mod schedule;
pub mod step;
pub mod validate;

/// The burn device type the trainer runs on (`Device::flex()` = the CPU backend), re-exported
/// so that studies and tests need not depend on burn themselves.
pub use burn::tensor::Device;
pub use error::TrainError;
pub use net::SlcfNet;
pub use options::TrainOptions;
pub use run::{train, TrainSummary};

/// The device training and the reference run on: burn's flex CPU backend, or with `gpu` a CUDA
/// device. Without the `gpu` feature, or without a usable GPU, `gpu = true` is a clear error.
pub fn device(gpu: bool) -> Result<Device, TrainError> {
    if !gpu {
        return Ok(Device::flex());
    }
    gpu_device()
}

#[cfg(feature = "gpu")]
fn gpu_device() -> Result<Device, TrainError> {
    // CUDA initialisation panics inside burn when no driver/GPU is present: probe it first.
    let has_gpu = std::path::Path::new("/dev/nvidia0").exists()
        || std::path::Path::new("/proc/driver/nvidia/version").exists();
    if !has_gpu {
        return Err(TrainError::NoGpu(
            "no NVIDIA GPU found (/dev/nvidia0 is absent)".into(),
        ));
    }
    match std::panic::catch_unwind(|| Device::cuda(0)) {
        Ok(d) => Ok(d),
        Err(_) => Err(TrainError::NoGpu(
            "the CUDA backend could not open device 0".into(),
        )),
    }
}

#[cfg(not(feature = "gpu"))]
fn gpu_device() -> Result<Device, TrainError> {
    Err(TrainError::NoGpu(
        "this build has no GPU backend; rebuild with `cargo build --release -p slcf-host --features gpu` on a machine with CUDA"
            .into(),
    ))
}
