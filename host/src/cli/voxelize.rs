//! `slcf voxelize`: the single-scan occupancy of one frame in the official packed `.bin` format.
use std::path::PathBuf;

use super::frame_args::FrameArgs;
use crate::kitti::voxels::write_packed;
use crate::kitti::Dataset;
use crate::voxelize::voxelize_frame;

/// Arguments of `slcf voxelize`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The frame to voxelize (`--data`, `--seq`, `--frame`).
    #[command(flatten)]
    pub at: FrameArgs,
    /// Output file (packed bits, 262,144 bytes, like `voxels/NNNNNN.bin`).
    #[arg(long)]
    pub out: PathBuf,
    /// Voxelize every kept point, ignoring the scan's point labels.
    #[arg(long)]
    pub no_labels: bool,
}

/// Voxelizes the frame and writes the packed occupancy; prints a summary line.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let ds = Dataset::open(&a.at.data)?;
    let seq = ds.sequence(&a.at.seq)?;
    let labelled = !a.no_labels && seq.has_labels(a.at.frame);
    let (packed, st) = voxelize_frame(seq, a.at.frame, !a.no_labels)?;
    write_packed(&a.out, &packed)?;
    let set: u32 = packed.iter().map(|b| b.count_ones()).sum();
    println!(
        "voxelize: seq {} frame {}: {set} voxels set -> {} (1 frame, {} points: {} voxelized, \
         {} out of range, {} ego, {} outside grid, {} non-finite skipped; labels {})",
        seq.name(),
        a.at.frame,
        a.out.display(),
        st.points,
        st.voxelized,
        st.out_of_range,
        st.ego,
        st.outside_grid,
        st.nonfinite,
        if labelled { "used" } else { "not used" },
    );
    Ok(())
}
