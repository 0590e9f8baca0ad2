//! `slcf eval`: f32 / f16 / int8 side by side on a real sequence; report, predictions, pictures.
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use super::quantize::{parse_ranges, DEFAULT_RANGES};
use crate::eval::{evaluate, EvalOptions, EvalOutcome, EvalPrecision, Int8Source, Progress};

/// Arguments of `slcf eval`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset root (holding `dataset/sequences/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Sequence to evaluate (e.g. 09), run in order with the hidden state carried.
    #[arg(long)]
    pub seq: String,
    /// The float (f32) `.slcf` model.
    #[arg(long)]
    pub model: PathBuf,
    /// The int8 `.slcf` model of the same configuration (default: quantize --model on --calib).
    #[arg(long)]
    pub int8: Option<PathBuf>,
    /// Calibration sequences for quantizing on the fly (default: 00,02,03,05,07 where present).
    #[arg(long, value_delimiter = ',')]
    pub calib: Vec<String>,
    /// At most this many frames per calibration sequence (default: all).
    #[arg(long)]
    pub calib_frames: Option<usize>,
    /// Range estimators of the quantization on the fly (as `slcf quantize --estimator`).
    #[arg(long, default_value = DEFAULT_RANGES)]
    pub estimator: String,
    /// Weight rounding of the quantization on the fly (as `slcf quantize --rounding`).
    #[arg(long, value_enum, default_value_t = crate::quantize::Rounding::Optimized)]
    pub rounding: crate::quantize::Rounding,
    /// Cross-layer equalization of the quantization on the fly (as `slcf quantize`).
    #[command(flatten)]
    pub eq: crate::cli::quantize::EqualizeArgs,
    /// Precisions, comma separated (f32 always runs: it is the reference).
    #[arg(long, value_delimiter = ',', default_value = "f32,f16,int8")]
    pub precision: Vec<String>,
    /// Only the first N frames of the sequence (at least 2).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Output folder: report.md, report.json, PRECISION/sequences/SS/predictions/, pictures/.
    #[arg(long, default_value = "target/slcf-eval")]
    pub out: PathBuf,
    /// Skip the pictures.
    #[arg(long)]
    pub no_pictures: bool,
    /// Step the precisions concurrently, one thread each (faster; timings then include the
    /// engines' contention).
    #[arg(long)]
    pub parallel: bool,
    /// Add the float reference (burn's forward pass of --model) as a column, with its
    /// agreement with the core f32 engine (needs the `train` feature).
    #[arg(long)]
    pub reference: bool,
}

/// A progress bar over the frames (and a spinner while calibrating), on stderr.
pub fn progress_bar() -> (ProgressBar, impl FnMut(Progress<'_>)) {
    let bar = ProgressBar::new_spinner();
    let b = bar.clone();
    let handler = move |p: Progress<'_>| match p {
        Progress::Calibrating { seq, frame, done } => {
            b.set_message(format!(
                "calibrating int8: seq {seq} frame {frame:06} ({done} frames)"
            ));
            b.tick();
        }
        Progress::Start { total } => {
            b.set_length(total as u64);
            b.set_position(0);
            b.set_style(
                ProgressStyle::with_template("{bar:30} {pos}/{len} frames [{elapsed}<{eta}] {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b.set_message("");
        }
        Progress::Frame { done, frame } => {
            b.set_position(done as u64);
            b.set_message(format!("frame {frame:06}"));
        }
    };
    (bar, handler)
}

/// Prints the outcome: the table, where the files are.
pub fn print_outcome(o: &EvalOutcome, out: &std::path::Path) {
    println!("{}", o.table);
    match &o.int8 {
        Some(Int8Source::File(p)) => println!("int8 model: {}", p.display()),
        Some(Int8Source::Quantized { sequences, frames }) => {
            println!(
                "int8 model: quantized on the fly on {} ({frames} frames)",
                sequences.join(",")
            )
        }
        None => {}
    }
    println!("report: {} and {}", o.markdown.display(), o.json.display());
    println!(
        "predictions: {} files under {}/PRECISION/sequences/",
        o.predictions,
        out.display()
    );
    if !o.pictures.is_empty() {
        println!(
            "pictures: {} files under {}",
            o.pictures.len(),
            out.join("pictures").display()
        );
    }
}

/// Runs `slcf eval`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let mut opts = EvalOptions::new(&a.data, &a.seq, &a.model, &a.out);
    opts.int8 = a.int8;
    opts.calib = a.calib;
    opts.calib_frames = a.calib_frames;
    opts.estimator = parse_ranges(&a.estimator)?;
    opts.rounding = a.rounding;
    opts.equalize = a.eq.options(None);
    opts.precisions = a
        .precision
        .iter()
        .map(|s| EvalPrecision::parse(s))
        .collect::<Result<_, _>>()?;
    opts.frames = a.frames;
    opts.pictures = !a.no_pictures;
    opts.reference = a.reference;
    opts.parallel = a.parallel;
    let (bar, mut handler) = progress_bar();
    let r = evaluate(&opts, &mut handler);
    bar.finish_and_clear();
    let o = r?;
    print_outcome(&o, &a.out);
    Ok(())
}
