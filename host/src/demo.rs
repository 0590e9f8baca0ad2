//! `slcf demo`: the whole chain on the real excerpt shipped in the repository.
//!
//! With no arguments: the SemanticKITTI excerpt under `data/demo/` (three consecutive frames of
//! kitti-mini sequence 09, see `data/demo/README.md`), the shipped model
//! `models/slcf-s.f32.slcf`, and `models/slcf-s.int8.slcf` when it exists (otherwise the f32
//! model is quantized on the excerpt itself, which the output says: calibrating on the frames
//! that are then evaluated flatters int8). Every precision is evaluated ([`crate::eval`]), plus
//! the float reference of the training framework when the build has the `train` feature; the
//! pictures are drawn and the report lands in `target/slcf-demo/`.
//!
//! Shipped paths are looked up relative to the working directory first, then relative to the
//! workspace this binary was built from, so `slcf demo` works from the repository root and from
//! elsewhere on the build machine.

pub mod excerpt;

pub use excerpt::{make_excerpt, ExcerptStats};

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::eval::{evaluate, EvalError, EvalOptions, EvalOutcome, EvalPrecision, Progress};
use crate::frames::FrameError;
use crate::kitti::KittiError;

/// The shipped excerpt, relative to the repository root.
pub const DEMO_DATA: &str = "data/demo";
/// The sequence of the excerpt.
pub const DEMO_SEQ: &str = "09";
/// The shipped float model, relative to the repository root.
pub const DEMO_MODEL: &str = "models/slcf-s.f32.slcf";
/// The shipped int8 model (optional), relative to the repository root.
pub const DEMO_INT8: &str = "models/slcf-s.int8.slcf";
/// Default output folder (relative to the working directory).
pub const DEMO_OUT: &str = "target/slcf-demo";

/// Errors of `slcf demo`.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The shipped float model is absent.
    #[error(
        "the demo's model {path} is absent: train it with `slcf train` (see models/README.md) or \
         give one with `slcf demo --model FILE`",
        path = path.display()
    )]
    MissingModel {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The shipped excerpt is absent.
    #[error("the demo's data {path} is absent (a checkout should have data/demo/; give another with --data)", path = path.display())]
    MissingData {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Reading the dataset (excerpt building).
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// Preparing a frame (excerpt building).
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// Writing the excerpt.
    #[error("{path}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The excerpt cannot be made as asked.
    #[error("excerpt: {0}")]
    Excerpt(String),
}

/// What the demo runs; [`DemoOptions::shipped`] gives the defaults.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// The excerpt's dataset root.
    pub data: PathBuf,
    /// The f32 model.
    pub model: PathBuf,
    /// The int8 model; `None`: quantize on the excerpt itself.
    pub int8: Option<PathBuf>,
    /// Output folder.
    pub out: PathBuf,
    /// Add the float reference column (burn's forward pass); default: when the build has the
    /// `train` feature.
    pub reference: bool,
}

/// `rel` under the working directory when it exists there, else under the workspace the crate
/// was built from when it exists there, else `rel` as given (for the error message).
pub fn shipped_path(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    let ws = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    if ws.exists() {
        return ws;
    }
    here
}

impl DemoOptions {
    /// The shipped excerpt and models, output to [`DEMO_OUT`].
    pub fn shipped() -> DemoOptions {
        let int8 = shipped_path(DEMO_INT8);
        DemoOptions {
            data: shipped_path(DEMO_DATA),
            model: shipped_path(DEMO_MODEL),
            int8: int8.is_file().then_some(int8),
            out: PathBuf::from(DEMO_OUT),
            reference: cfg!(feature = "train"),
        }
    }
}

/// The result of a demo run.
#[derive(Clone, Debug)]
pub struct DemoOutcome {
    /// The evaluation.
    pub eval: EvalOutcome,
    /// One line on where int8 came from.
    pub int8_note: String,
    /// Wall time of the whole run, seconds.
    pub seconds: f64,
}

/// Runs the demo: every precision on every frame of the excerpt, pictures included.
pub fn run_demo(
    opts: &DemoOptions,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<DemoOutcome, DemoError> {
    let t0 = Instant::now();
    if !opts.model.is_file() {
        return Err(DemoError::MissingModel {
            path: opts.model.clone(),
        });
    }
    if !opts.data.join("dataset").join("sequences").is_dir() {
        return Err(DemoError::MissingData {
            path: opts.data.clone(),
        });
    }
    let mut e = EvalOptions::new(&opts.data, DEMO_SEQ, &opts.model, &opts.out);
    e.precisions = EvalPrecision::ALL.to_vec();
    e.int8 = opts.int8.clone();
    e.reference = opts.reference;
    // The demo is about seeing the chain work quickly: engines side by side.
    e.parallel = true;
    let int8_note = match &opts.int8 {
        Some(p) => format!("int8: {}", p.display()),
        None => {
            e.calib = vec![DEMO_SEQ.to_string()];
            format!(
                "int8: {DEMO_INT8} is absent, so the f32 model was quantized on the demo excerpt itself \
                 (calibrated on the very frames evaluated: int8 figures are flattered)"
            )
        }
    };
    e.extra_notes.push(format!("slcf demo: {int8_note}."));
    let eval = evaluate(&e, progress)?;
    Ok(DemoOutcome {
        eval,
        int8_note,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
