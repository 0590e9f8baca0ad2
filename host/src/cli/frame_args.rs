//! The arguments that name one frame of a dataset sequence, shared by the per-frame commands
//! (`slcf gt`, `slcf voxelize`) through `#[command(flatten)]`.
use std::path::PathBuf;

/// `--data`, `--seq`, `--frame`: the frame a per-frame command reads.
#[derive(clap::Args, Debug, Clone)]
pub struct FrameArgs {
    /// Dataset root (the folder holding `dataset/sequences/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Sequence name (`05`; `5` also works).
    #[arg(long)]
    pub seq: String,
    /// Frame number N.
    #[arg(long)]
    pub frame: u32,
}
