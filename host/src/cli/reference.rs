//! `slcf reference`: the float reference (burn forward) of a `.slcf` f32/f16 model on a sequence.
use std::path::PathBuf;

/// Arguments of `slcf reference`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The float model file (`.slcf`, f32 or f16).
    #[arg(long)]
    pub model: PathBuf,
    /// SemanticKITTI root.
    #[arg(long)]
    pub data: PathBuf,
    /// Sequence.
    #[arg(long)]
    pub seq: String,
    /// Only the first N frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Cache directory of prepared frames.
    #[arg(long, default_value = "target/slcf-cache")]
    pub cache: PathBuf,
}

/// Runs `slcf reference`: prints per-frame label statistics and the sequence's scores.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let r = crate::train::reference::reference(&a.model, &a.data, &a.seq, a.max_frames, &a.cache)?;
    for f in &r.frames {
        let hist: Vec<String> = f
            .histogram
            .iter()
            .enumerate()
            .filter(|(_, &n)| n > 0)
            .map(|(c, n)| format!("{c}:{n}"))
            .collect();
        println!(
            "seq {} frame {:06}: occupied {} / {} voxels at L1; labels {}",
            r.seq,
            f.frame,
            f.occupied,
            f.voxels,
            hist.join(" ")
        );
    }
    println!(
        "seq {}: FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2} (accumulated-GT, 1:1)",
        r.seq,
        100.0 * r.fov.iou,
        100.0 * r.fov.miou,
        100.0 * r.full.iou,
        100.0 * r.full.miou
    );
    Ok(())
}
