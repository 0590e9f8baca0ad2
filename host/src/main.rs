//! The `slcf` binary: parses the command line and reports errors with a non-zero exit status.
#![forbid(unsafe_code)]
use clap::Parser;

fn main() {
    let cli = slcf_host::cli::Cli::parse();
    if let Err(e) = slcf_host::cli::run(cli) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
