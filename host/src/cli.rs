//! The `slcf` command line: one submodule per subcommand, each with its `Args` and `run`.
use clap::{Parser, Subcommand};

/// slcf: semantic scene completion from camera + LiDAR, f32 and int8, host toolchain.
#[derive(Parser, Debug)]
#[command(name = "slcf", version, about)]
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand of `slcf`.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print the SemanticKITTI sequences and frames found under a dataset root.
    Info(info::Args),
    /// Print the engine's memory plan (buffers, bytes, offsets, lifetimes) and `arena_bytes: N`.
    Budget(budget::Args),
    /// Quantize a float model to int8 on calibration frames (post-training, static).
    Quantize(quantize::Args),
    /// Evaluate f32, f16 and int8 side by side on a sequence: report, predictions, pictures.
    Eval(eval::Args),
    /// The whole chain on the real excerpt shipped in data/demo/ (no arguments needed).
    Demo(demo::Args),
    /// Voxelize one scan into the official packed `.bin` occupancy (bit for bit).
    Voxelize(voxelize::Args),
    /// Build the accumulated ground truth of a frame: `.label` (raw ids) + `.invalid`.
    Gt(gt::Args),
    /// Per-stage milliseconds of the engine on a real frame (state carried, medians).
    Bench(bench::Args),
    /// Run the firmware in QEMU (Cortex-A53 / Cortex-M7) on real frames; compare with the host.
    FwRun(fw_run::Args),
    /// Write a float model's weights and configuration as safetensors (for PyTorch).
    Export(weights::ExportArgs),
    /// Make an f32 model from a safetensors file (weights trained in PyTorch, say).
    Import(weights::ImportArgs),
    /// Train SLCF-S with burn on SemanticKITTI sequences; validate, checkpoint, export `.slcf`.
    #[cfg(feature = "train")]
    Train(train::Args),
    /// Run the float reference (burn forward) of a float `.slcf` model on a sequence.
    #[cfg(feature = "train")]
    Reference(reference::Args),
}

/// Runs a parsed command line; the error is printed by `main` and sets a non-zero exit status.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Budget(a) => budget::run(a),
        Command::Quantize(a) => quantize::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Voxelize(a) => voxelize::run(a),
        Command::Gt(a) => gt::run(a),
        Command::FwRun(a) => fw_run::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Export(a) => weights::export(a),
        Command::Import(a) => weights::import(a),
        #[cfg(feature = "train")]
        Command::Train(a) => train::run(a),
        #[cfg(feature = "train")]
        Command::Reference(a) => reference::run(a),
    }
}

pub mod bench;
pub mod budget;
pub mod demo;
pub mod eval;
pub mod frame_args;
pub mod fw_run;
pub mod gt;
pub mod info;
pub mod quantize;
#[cfg(feature = "train")]
pub mod reference;
#[cfg(feature = "train")]
pub mod train;
pub mod voxelize;
pub mod weights;
