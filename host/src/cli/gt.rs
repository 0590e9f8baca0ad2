//! `slcf gt`: accumulated ground truth of one frame as a SemanticKITTI `.label` + `.invalid`.
use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use super::frame_args::FrameArgs;
use crate::gt::{build, class_histogram, GtOptions, InvalidSource, DEFAULT_HORIZON};
use crate::kitti::Dataset;

/// Arguments of `slcf gt`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The frame N (`--data`, `--seq`, `--frame`).
    #[command(flatten)]
    pub at: FrameArgs,
    /// K: accumulate the labelled scans N..=N+K that exist.
    #[arg(long, default_value_t = DEFAULT_HORIZON)]
    pub horizon: u32,
    /// Output `.label` (u16 raw ids, 0 = empty); the `.invalid` is written next to it.
    #[arg(long)]
    pub out: PathBuf,
}

/// Builds and writes the ground truth; prints a summary line.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let t0 = Instant::now();
    let ds = Dataset::open(&a.at.data)?;
    let seq = ds.sequence(&a.at.seq)?;
    let last = a.at.frame.saturating_add(a.horizon);
    let n = seq
        .frames()
        .iter()
        .filter(|&&j| j >= a.at.frame && j <= last)
        .count();
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} scans {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("accumulate");
    let opts = GtOptions {
        horizon: a.horizon,
        tr_override: None,
    };
    let gt = build(seq, a.at.frame, &opts, &mut |_| bar.inc(1))?;
    bar.set_position(n as u64);
    bar.finish_and_clear();
    let (invalid, source) = if gt.real_invalid.is_some() {
        gt.invalid()
    } else {
        let tb = ProgressBar::new_spinner();
        tb.set_message(format!(
            "tracing visibility from {} sensor positions",
            gt.sensors.len()
        ));
        tb.enable_steady_tick(std::time::Duration::from_millis(200));
        let inv = gt.invalid();
        tb.finish_and_clear();
        inv
    };
    let inv_path = gt.write(&a.out, &invalid)?;
    let hist = class_histogram(&gt.classes_with(&invalid));
    let labelled: usize = hist.iter().take(20).skip(1).sum();
    let invalid_n = invalid.iter().filter(|&&v| v != 0).count();
    println!(
        "gt: seq {} frame {}: {} voxels with a raw label written -> {} (+ {}, {} invalid, {}); \
         {labelled} in classes 1-19 after invalid; frames used: {} ({}..={}); {} points voxelized; \
         {:.1} s (accumulated-GT, not official)",
        seq.name(),
        a.at.frame,
        gt.labelled_voxels(),
        a.out.display(),
        inv_path.display(),
        invalid_n,
        match source {
            InvalidSource::Real => "real .invalid",
            InvalidSource::Computed => "computed .invalid",
        },
        gt.frames_used.len(),
        gt.frames_used.first().copied().unwrap_or(a.at.frame),
        gt.frames_used.last().copied().unwrap_or(a.at.frame),
        gt.stats.voxelized,
        t0.elapsed().as_secs_f64(),
    );
    Ok(())
}
