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
    /// Train SLCF-S with burn on SemanticKITTI sequences; validate, checkpoint, export `.slcf`.
    #[cfg(feature = "train-wip")]
    Train(train::Args),
    /// Run the float reference (burn forward) of a float `.slcf` model on a sequence.
    #[cfg(feature = "train-wip")]
    Reference(reference::Args),
}

/// Runs a parsed command line; the error is printed by `main` and sets a non-zero exit status.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Budget(a) => budget::run(a),
        Command::Quantize(a) => quantize::run(a),
        #[cfg(feature = "train-wip")]
        Command::Train(a) => train::run(a),
        #[cfg(feature = "train-wip")]
        Command::Reference(a) => reference::run(a),
    }
}

pub mod budget;
pub mod info;
pub mod quantize;
#[cfg(feature = "train-wip")]
pub mod reference;
#[cfg(feature = "train-wip")]
pub mod train;
