//! `slcf info`: what a dataset root contains.
use std::path::PathBuf;

/// Arguments of `slcf info`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset root (the folder holding `dataset/sequences/`).
    #[arg(long)]
    pub data: PathBuf,
}

/// Lists the sequences under `--data`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let seqs = a.data.join("dataset").join("sequences");
    let mut names: Vec<String> = std::fs::read_dir(&seqs)
        .map_err(|e| format!("{}: {e}", seqs.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for n in names {
        println!("{n}");
    }
    Ok(())
}
