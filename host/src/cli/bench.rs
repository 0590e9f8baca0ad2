//! `slcf bench`: per-stage milliseconds of the engine on a real frame.
use std::path::PathBuf;

use slcf_core::kernels::{self, Kernels, REFERENCE};

use crate::bench::run as bench_run;
use crate::frames::SequenceInputs;
use crate::kitti::Dataset;
use crate::model_io::LoadedModel;

/// Which kernels to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KernelsArg {
    /// The optimized kernels selected for this CPU, one thread (for an f32 or f16 model the
    /// host's SIMD float kernels).
    Auto,
    /// Two threads: the host's two-thread split of the int8 kernels; for an f32 or f16 model
    /// the SIMD float kernels on a two-thread pool.
    TwoThreads,
    /// The scalar reference kernels (the oracle).
    Reference,
}

/// Arguments of `slcf bench`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model file (any precision).
    #[arg(long, default_value = "models/slcf-s.int8.slcf")]
    pub model: PathBuf,
    /// Dataset root (holding dataset/sequences/).
    #[arg(long, default_value = "../shared/kitti-mini")]
    pub data: PathBuf,
    /// Sequence whose frames 0 and 1 are stepped alternately (state carried).
    #[arg(long, default_value = "09")]
    pub seq: String,
    /// Timed frames (after one warm-up frame).
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Kernels to time.
    #[arg(long, value_enum, default_value_t = KernelsArg::Auto)]
    pub kernels: KernelsArg,
    /// Compute every row of the int8 encoder convs (turns the FoV saving off, for comparison).
    #[arg(long)]
    pub no_row_skip: bool,
}

/// Runs `slcf bench`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    if a.frames == 0 {
        return Err("--frames must be at least 1".into());
    }
    let loaded = LoadedModel::load(&a.model)?;
    let model = loaded.file();
    let cfg = *model.config();
    let data = Dataset::open(&a.data)?;
    let seq = SequenceInputs::open(&data, &a.seq)?;
    let frames = match seq.frames.get(..2) {
        Some(&[f0, f1]) => vec![seq.load(&cfg, f0)?, seq.load(&cfg, f1)?],
        _ => {
            return Err(format!(
                "sequence {} has {} frames; bench needs two consecutive ones",
                a.seq,
                seq.frames.len()
            )
            .into())
        }
    };
    let float = cfg.precision != slcf_core::config::Precision::Int8;
    let (k, threads): (&'static dyn Kernels, usize) = match a.kernels {
        KernelsArg::Auto => (kernels::select(), 1),
        KernelsArg::TwoThreads => (&crate::threads::TWO_THREADS, 1),
        KernelsArg::Reference => (&REFERENCE, 1),
    };
    #[cfg(feature = "train")]
    let (k, threads) = match a.kernels {
        KernelsArg::Auto if float => (crate::float_kernels::for_model(model), 1),
        KernelsArg::TwoThreads if float => (crate::float_kernels::for_model(model), 2),
        _ => (k, threads),
    };
    println!(
        "slcf bench: {} ({:?}, {:.2} GMAC/frame), sequence {} frames {}-{} alternately, {} timed frames, kernels {:?}",
        a.model.display(),
        cfg.precision,
        cfg.frame_macs() as f64 / 1e9,
        a.seq,
        frames[0].frame,
        frames[1].frame,
        a.frames,
        a.kernels
    );
    let timed = || bench_run(model, &seq.camera, &frames, k, a.frames, !a.no_row_skip);
    // The float kernels run on rayon: confine them to the thread count being timed.
    #[cfg(feature = "train")]
    let r = if float {
        crate::float_kernels::with_threads(threads, timed)?
    } else {
        timed()
    };
    #[cfg(not(feature = "train"))]
    let r = {
        let _ = (float, threads);
        timed()
    };
    let r = r.map_err(|e| format!("engine on {} sequence {}: {e:?}", a.model.display(), a.seq))?;
    println!(
        "{:<14} {:>9} {:>7} {:>9} {:>8}",
        "stage", "ms", "%", "MMAC", "GMAC/s"
    );
    let sum: f64 = r.rows.iter().map(|x| x.ms).sum();
    for row in &r.rows {
        let gmacs = if row.macs > 0 && row.ms > 0.0 {
            format!("{:.1}", row.macs as f64 / row.ms / 1e6)
        } else {
            String::new()
        };
        println!(
            "{:<14} {:>9.3} {:>6.1}% {:>9.1} {:>8}",
            row.stage.name(),
            row.ms,
            100.0 * row.ms / sum.max(1e-12),
            row.macs as f64 / 1e6,
            gmacs
        );
    }
    let conv_ms: f64 = r.rows.iter().filter(|x| x.macs > 0).map(|x| x.ms).sum();
    println!(
        "sum of stages {sum:.2} ms (convs {conv_ms:.2} ms, other {:.2} ms); whole frame median {:.2} ms over {} frames ({:.1} GMAC/s)",
        sum - conv_ms,
        r.frame_ms,
        r.frames,
        cfg.frame_macs() as f64 / r.frame_ms.max(1e-12) / 1e6
    );
    let rows: Vec<String> = r
        .encoder_rows
        .iter()
        .filter(|&&(_, _, t)| t > 0)
        .map(|&(l, d, t)| format!("{} {:.1} %", l.name(), 100.0 * d as f64 / t as f64))
        .collect();
    if !rows.is_empty() {
        println!(
            "FoV saving, output rows computed: {}{}",
            rows.join(", "),
            if a.no_row_skip {
                " (--no-row-skip)"
            } else {
                ""
            }
        );
    }
    Ok(())
}
