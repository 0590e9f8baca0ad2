//! `slcf quantize`: post-training static int8 quantization of a float model.
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use crate::kitti::Dataset;
use slcf_core::model::quant::ACTS;

use crate::quantize::{quantize_file, EqualizeOptions, Estimator, Ranges, Rounding};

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
    /// Range estimators, comma separated: the default one (`minmax`, `percentile:P` e.g.
    /// `percentile:99.99`, or `mse`: the clipping of least quantize-dequantize error on the
    /// calibration sample), then `ACT=ESTIMATOR` overrides by activation name (`h1`, `e3`...).
    #[arg(long, default_value = DEFAULT_RANGES)]
    pub estimator: String,
    /// Weight rounding: `optimized` (least conv output error on the calibration frames; see
    /// `quantize::rounding`) or `nearest`.
    #[arg(long, value_enum, default_value_t = Rounding::Optimized)]
    pub rounding: Rounding,
    /// Cross-layer equalization.
    #[command(flatten)]
    pub eq: EqualizeArgs,
    /// Also write the equalized float model (same function as --model) to this file (feature
    /// `studies`: the input of the quantization studies of models/README.md).
    #[cfg(feature = "studies")]
    #[arg(long, conflicts_with = "no_equalize")]
    pub save_equalized: Option<PathBuf>,
    /// Output int8 `.slcf` file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Cross-layer equalization flags, shared by `slcf quantize` and `slcf eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EqualizeArgs {
    /// Strength BETA in (0, 1] of the cross-layer equalization done before quantizing (see
    /// `quantize::equalize`): per-channel factors moved from each activation into its producer
    /// and consumers so that the channels of a tensor span similar ranges; the float function
    /// is unchanged.
    #[arg(long, value_name = "BETA", default_value_t = EqualizeOptions::RECOMMENDED_BETA)]
    pub equalize: f32,
    /// Largest equalization factor of one channel.
    #[arg(long, value_name = "G", default_value_t = crate::quantize::equalize::MAX_GAIN)]
    pub equalize_max_gain: f32,
    /// Quantize without cross-layer equalization.
    #[arg(long)]
    pub no_equalize: bool,
}

impl EqualizeArgs {
    /// The options these flags ask for (`None` with `--no-equalize`).
    pub fn options(&self, save: Option<PathBuf>) -> Option<EqualizeOptions> {
        (!self.no_equalize).then_some(EqualizeOptions {
            beta: self.equalize,
            max_gain: self.equalize_max_gain,
            save,
        })
    }
}

/// The `--estimator` default: [`Ranges::recommended`].
pub const DEFAULT_RANGES: &str = "mse,h1=percentile:99.95";

/// Parses `--estimator`: `EST[,ACT=EST]...` (see [`parse_estimator`]).
pub fn parse_ranges(s: &str) -> Result<Ranges, String> {
    let mut items = s.split(',').map(str::trim);
    let first = items.next().unwrap_or_default();
    let mut r = Ranges::from(parse_estimator(first)?);
    for it in items {
        let Some((name, est)) = it.split_once('=') else {
            return Err(format!(
                "--estimator: `{it}` is not `ACT=ESTIMATOR` (only the first item has no name)"
            ));
        };
        let id = ACTS
            .iter()
            .copied()
            .find(|a| a.name() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = ACTS.iter().map(|a| a.name()).collect();
                format!(
                    "--estimator: no activation `{name}` (one of {})",
                    names.join(", ")
                )
            })?;
        r.overrides.push((id, parse_estimator(est)?));
    }
    Ok(r)
}

/// Parses one estimator: `minmax` / `percentile:P` / `mse`.
pub fn parse_estimator(s: &str) -> Result<Estimator, String> {
    if s == "minmax" {
        return Ok(Estimator::MinMax);
    }
    if s == "mse" {
        return Ok(Estimator::Mse);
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
        "--estimator: `{s}` is none of `minmax`, `percentile:P`, `mse`"
    ))
}

/// Runs calibration and writes the int8 model.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let est = parse_ranges(&a.estimator)?;
    let data = Dataset::open(&a.data)?;
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} calibrating {msg} [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    #[cfg(feature = "studies")]
    let save_equalized = a.save_equalized.clone();
    #[cfg(not(feature = "studies"))]
    let save_equalized = None;
    let eq = a.eq.options(save_equalized);
    let mut n = 0usize;
    let q = quantize_file(
        &a.model,
        &data,
        &a.calib,
        a.frames,
        est.clone(),
        a.rounding,
        eq.as_ref(),
        &a.out,
        |s, f| {
            n += 1;
            bar.set_message(format!("seq {s} frame {f} ({n} frame runs)"));
            bar.tick();
        },
    )?;
    bar.finish_and_clear();
    let eq_desc = match &eq {
        Some(e) => format!("equalization beta {} up to {}x", e.beta, e.max_gain),
        None => "no equalization".to_string(),
    };
    println!(
        "calibrated on {} frames of {:?} (estimator {}, rounding {:?}, {eq_desc})",
        q.frames, a.calib, a.estimator, a.rounding
    );
    for g in &q.gains {
        let gains: Vec<String> = g.gains.iter().map(|x| format!("{x:.2}")).collect();
        println!(
            "  equalized {:<11} channel range spread {:>7.1}x  gains {}",
            g.name,
            g.spread,
            gains.join(" ")
        );
    }
    for id in slcf_core::model::quant::ACTS {
        let p = q.params.act[id.index()];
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

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::model::quant::ActId;

    #[test]
    fn the_default_ranges_are_the_recommended_ones() {
        assert_eq!(parse_ranges(DEFAULT_RANGES).unwrap(), Ranges::recommended());
    }

    #[test]
    fn overrides_name_activations() {
        let r = parse_ranges("percentile:99.9, e3=mse,h2=minmax").unwrap();
        assert_eq!(r.of(ActId::E3), Estimator::Mse);
        assert_eq!(r.of(ActId::H2), Estimator::MinMax);
        assert_eq!(r.of(ActId::Hd), Estimator::Percentile(99.9));
    }

    #[test]
    fn bad_estimators_are_named() {
        let e = parse_ranges("mse,h9=minmax").unwrap_err();
        assert!(e.contains("no activation `h9`") && e.contains("h1"), "{e}");
        assert!(parse_ranges("mse,minmax")
            .unwrap_err()
            .contains("ACT=ESTIMATOR"));
        assert!(parse_ranges("mse,h1=percentile:20")
            .unwrap_err()
            .contains("50..=100"));
        assert!(parse_ranges("avg").unwrap_err().contains("none of"));
    }
}
