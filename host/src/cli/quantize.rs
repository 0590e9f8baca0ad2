//! `slcf quantize`: post-training static int8 quantization of a float model.
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use crate::kitti::Dataset;
use crate::quantize::{quantize_file, Estimator};

/// Arguments of `slcf quantize`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The float (f32) `.slcf` model.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset root (holding `dataset/sequences/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Calibration sequences, comma separated (run in order, hidden state carried).
    #[arg(long, value_delimiter = ',', required = true)]
    pub calib: Vec<String>,
    /// At most this many frames per calibration sequence (default: all).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Range estimator: `minmax` or `percentile:P` (e.g. `percentile:99.99`).
    #[arg(long, default_value = "percentile:99.99")]
    pub estimator: String,
    /// Output int8 `.slcf` file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Parses `minmax` / `percentile:P`.
pub fn parse_estimator(s: &str) -> Result<Estimator, String> {
    if s == "minmax" {
        return Ok(Estimator::MinMax);
    }
    if let Some(p) = s.strip_prefix("percentile:") {
        let v: f64 = p
            .parse()
            .map_err(|_| format!("--estimator: `{p}` is not a number"))?;
        if !(50.0..=100.0).contains(&v) {
            return Err(format!("--estimator: percentile {v} must be in 50..=100"));
        }
        return Ok(Estimator::Percentile(v));
    }
    Err(format!(
        "--estimator: `{s}` is neither `minmax` nor `percentile:P`"
    ))
}

/// Runs calibration and writes the int8 model.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let est = parse_estimator(&a.estimator)?;
    let data = Dataset::open(&a.data)?;
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} calibrating {msg} [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let mut n = 0usize;
    let q = quantize_file(&a.model, &data, &a.calib, a.frames, est, &a.out, |s, f| {
        n += 1;
        bar.set_message(format!("seq {s} frame {f} ({n} frames)"));
        bar.tick();
    })?;
    bar.finish_and_clear();
    println!("calibrated on {n} frames of {:?} ({:?})", a.calib, est);
    for id in slcf_core::model::quant::ACTS {
        let p = q.act[id.index()];
        println!(
            "  {:<7} scale {:.6e}  zero point {:>4}",
            id.name(),
            p.scale,
            p.zero_point
        );
    }
    println!("wrote {}", a.out.display());
    Ok(())
}
