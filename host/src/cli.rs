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
}

/// Runs a parsed command line; the error is printed by `main` and sets a non-zero exit status.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Info(a) => info::run(a),
    }
}

pub mod info;
