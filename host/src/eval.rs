//! `slcf eval`: accuracy against quantization on a real sequence (docs/conventions.md "Numerics").
//!
//! One pass over the sequence, frames in order, every precision's engine stepping the same
//! frame inputs with its own recurrent state:
//!
//! - **f32** ([`Precision::F32`]) is the model given with `--model`; it is always run, as the
//!   reference of agreement and SQNR;
//! - **f16** is converted from it in memory ([`f16_model`]);
//! - **int8** is the file given with `--int8` (checked to be of the same configuration), or the
//!   f32 model quantized on the fly on calibration sequences ([`crate::quantize`]).
//!
//! Per frame and precision the L1 labels are brought to 1:1 (`Engine::labels_full`) and:
//! scored against the ground truth ([`truth`]: official `voxels/*.label` where present, else
//! accumulated-GT) in the camera FoV (voxel centres projecting into the crop, computed at 1:1)
//! and on the full grid; compared with the previous frame's prediction warped into the current
//! grid (temporal consistency, in the overlap inside the FoV of both frames); compared with the
//! f32 labels (agreement); written in the SemanticKITTI submission layout; drawn ([`figures`]).
//! Per-layer SQNR compares each engine's activations with the f32 engine's on the same frame
//! ([`probe`]). Time per frame is the wall time of `Engine::step` minus the time the probe
//! spent copying activations.

pub mod figures;
pub mod margin;
pub mod models;
pub mod probe;
#[cfg(feature = "train")]
pub mod reference;
pub mod truth;

pub use models::{config_differences, f16_model, load_float, load_int8};
pub use probe::{Capture, SizeMismatch, SqnrAccumulator};

use std::path::{Path, PathBuf};
use std::time::Instant;

use slcf_core::config::Precision;
use slcf_core::fov::{self, NO_PIXEL};
use slcf_core::graph::{Engine, EngineError, FrameInputs};
use slcf_core::grid::{upsample_nearest, Grid, FULL, FULL_LEN};
use slcf_core::metrics::{accumulate_consistency, ConfusionMatrix, Mask, MetricsError};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_core::pose::{cur_to_prev, Rigid};
use slcf_core::warp::{self, OUTSIDE};

use crate::frames::{FrameError, SequenceInputs};
use crate::gt::{GtError, InvalidSource};
use crate::kitti::dataset::frame_stem;
use crate::kitti::{Dataset, KittiError};
use crate::model_io::{AlignedModelBytes, ModelIoError};
use crate::pictures::{column_mask_pixels, PictureError};
use crate::quantize::{quantize_in_memory, EqualizeOptions, QuantizeError, Ranges, Rounding};
use crate::report::model::median;
use crate::report::{
    write_submission, GtKind, LayerSqnr, PrecisionAccumulator, PrecisionReport, Report, ReportError,
};

/// The calibration sequences used when `--calib` is not given: the training sequences of
/// kitti-mini / SemanticKITTI that are present under the dataset root.
pub const DEFAULT_CALIB: [&str; 5] = ["00", "02", "03", "05", "07"];

/// Where the temporal consistency is measured (stored in the report).
pub const CONSISTENCY_REGION: &str = "overlap of consecutive frames, inside the camera FoV of both";

/// The precision every other is compared with (agreement, SQNR, difference pictures).
pub const BASE: &str = "f32";

/// The column name of the training framework's float forward pass (`train` feature).
pub const FLOAT_REFERENCE: &str = "reference";

/// A precision `slcf eval` can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum EvalPrecision {
    /// The f32 model as given (the reference).
    F32,
    /// f16 weights and activations, converted from the f32 model.
    F16,
    /// int8, from `--int8` or quantized on the fly.
    Int8,
}

impl EvalPrecision {
    /// All precisions, in the order they run and are reported.
    pub const ALL: [EvalPrecision; 3] =
        [EvalPrecision::F32, EvalPrecision::F16, EvalPrecision::Int8];

    /// The name used on the command line, in the report and in paths ("f32", "f16", "int8").
    pub const fn name(self) -> &'static str {
        match self {
            EvalPrecision::F32 => "f32",
            EvalPrecision::F16 => "f16",
            EvalPrecision::Int8 => "int8",
        }
    }

    /// Parses a name of [`EvalPrecision::name`].
    pub fn parse(s: &str) -> Result<EvalPrecision, EvalError> {
        EvalPrecision::ALL
            .into_iter()
            .find(|p| p.name() == s.trim())
            .ok_or_else(|| EvalError::BadPrecision(s.to_string()))
    }

    /// The engine precision.
    pub const fn precision(self) -> Precision {
        match self {
            EvalPrecision::F32 => Precision::F32,
            EvalPrecision::F16 => Precision::F16,
            EvalPrecision::Int8 => Precision::Int8,
        }
    }
}

/// Errors of an evaluation; each names the file, sequence, frame or precision at fault.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Reading the dataset.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// Preparing a frame's engine inputs.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// Reading a model file.
    #[error(transparent)]
    Model(#[from] ModelIoError),
    /// Calibration / quantization on the fly.
    #[error("quantizing on the fly: {0}")]
    Quantize(#[from] QuantizeError),
    /// Building the accumulated ground truth.
    #[error("ground truth: {0}")]
    Gt(#[from] GtError),
    /// Writing the report or a prediction file.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// Drawing or writing a picture.
    #[error("picture: {0}")]
    Picture(#[from] PictureError),
    /// A model's `L.eq` equalization factors are unusable.
    #[error("{precision} model: {why}")]
    Equalization {
        /// The precision whose model it is.
        precision: &'static str,
        /// What is wrong.
        why: String,
    },
    /// The f32 top-2 margins of a frame could not be computed.
    #[error("frame {frame}: f32 class margins: {source}")]
    Margin {
        /// The frame (file stem).
        frame: String,
        /// Why.
        source: margin::MarginError,
    },
    /// The sequence has fewer than two frames to evaluate.
    #[error(
        "sequence {seq}: {frames} frame(s) to evaluate{limit}; eval needs at least two consecutive \
         frames (temporal consistency compares frame t with frame t-1)"
    )]
    TooFewFrames {
        /// The sequence.
        seq: String,
        /// Frames that would be evaluated.
        frames: usize,
        /// ", limited by --frames N" when `--frames` cut it.
        limit: String,
    },
    /// `--model` is not an f32 model.
    #[error(
        "--model {path}: is a {found:?} model; --model takes the float (f32) model, from which \
         f16 is derived and int8 quantized (give an int8 file with --int8)",
        path = path.display()
    )]
    NotFloatModel {
        /// The file.
        path: PathBuf,
        /// Its precision.
        found: Precision,
    },
    /// `--int8` is not an int8 model.
    #[error("--int8 {path}: is a {found:?} model, not an int8 one", path = path.display())]
    NotInt8Model {
        /// The file.
        path: PathBuf,
        /// Its precision.
        found: Precision,
    },
    /// The int8 file was calibrated / quantized from a different configuration.
    #[error(
        "--int8 {int8} was quantized from a different configuration than --model {model} \
         ({fields}); quantize this model with `slcf quantize --model {model} ...`",
        int8 = int8.display(),
        model = model.display(),
        fields = fields.join("; ")
    )]
    ConfigMismatch {
        /// The int8 file.
        int8: PathBuf,
        /// The f32 model.
        model: PathBuf,
        /// The differing fields, `"field: f32 value vs int8 value"`.
        fields: Vec<String>,
    },
    /// No calibration sequence is present for quantizing on the fly.
    #[error(
        "{root}: none of the calibration sequences {tried:?} is present; give --int8 FILE or \
         --calib SS,...",
        root = root.display()
    )]
    NoCalibration {
        /// The dataset root.
        root: PathBuf,
        /// The sequences looked for.
        tried: Vec<String>,
    },
    /// A precision name that is not f32, f16 or int8.
    #[error("--precision: `{0}` is not one of f32, f16, int8")]
    BadPrecision(String),
    /// The engine failed.
    #[error("{precision} engine, sequence {seq}, frame {frame}: {err:?}")]
    Engine {
        /// The precision.
        precision: &'static str,
        /// The sequence.
        seq: String,
        /// The frame ("setup" before the first one).
        frame: String,
        /// The engine's error.
        err: EngineError,
    },
    /// A metric rejected its inputs (a size or label bug; reported, not panicked).
    #[error("{what}, frame {frame}: {source}")]
    Metrics {
        /// Which metric.
        what: &'static str,
        /// The frame.
        frame: String,
        /// The error.
        source: MetricsError,
    },
    /// The FoV or warp tables could not be built.
    #[error("sequence {seq}: {what}")]
    Geometry {
        /// The sequence.
        seq: String,
        /// What failed.
        what: String,
    },
    /// Two engines reported an activation of different sizes (an engine bug).
    #[error("SQNR of {precision}: activation `{act}` has {other} values, f32 has {reference}")]
    Activation {
        /// The precision compared.
        precision: &'static str,
        /// The activation.
        act: &'static str,
        /// f32 values.
        reference: usize,
        /// Values of the other precision.
        other: usize,
    },
    /// An engine's worker thread panicked (a bug; reported, not propagated).
    #[error("an engine thread panicked on {0}")]
    Worker(String),
    /// The float reference (burn forward) failed.
    #[error("float reference (burn): {0}")]
    Reference(String),
    /// The float reference was asked for in a build without the `train` feature.
    #[error(
        "the float reference column needs the training framework: rebuild with the `train` \
         feature (on by default: `cargo build --release -p slcf-host`)"
    )]
    NoReference,
    /// Converting a model failed.
    #[error("{what}: {why}")]
    Convert {
        /// Which conversion.
        what: &'static str,
        /// Why.
        why: String,
    },
}

/// What an evaluation runs (the `slcf eval` arguments).
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Dataset root (holding `dataset/sequences/`).
    pub data: PathBuf,
    /// Sequence to evaluate.
    pub seq: String,
    /// The f32 model.
    pub model: PathBuf,
    /// The int8 model; `None`: quantize `model` on the fly on `calib`.
    pub int8: Option<PathBuf>,
    /// Calibration sequences for quantizing on the fly; empty: [`DEFAULT_CALIB`] present under
    /// `data`.
    pub calib: Vec<String>,
    /// At most this many calibration frames per sequence (`None`: all).
    pub calib_frames: Option<usize>,
    /// Range estimators of the quantization on the fly.
    pub estimator: Ranges,
    /// Weight rounding of the quantization on the fly.
    pub rounding: Rounding,
    /// Cross-layer equalization before the quantization on the fly (`None`: none).
    pub equalize: Option<EqualizeOptions>,
    /// Precisions to run (f32 is always added: it is the reference).
    pub precisions: Vec<EvalPrecision>,
    /// Only the first N frames of the sequence.
    pub frames: Option<usize>,
    /// Output folder.
    pub out: PathBuf,
    /// Write the pictures.
    pub pictures: bool,
    /// Notes appended to the report's notes (e.g. the demo's caveats).
    pub extra_notes: Vec<String>,
    /// Step the precisions' engines concurrently, one thread each (faster; the times per frame
    /// then include the contention of the engines for cores and memory).
    pub parallel: bool,
    /// Add the float reference (the training framework's forward pass) as a column
    /// ([`FLOAT_REFERENCE`]); needs the `train` feature.
    pub reference: bool,
}

impl EvalOptions {
    /// Options with the defaults of `slcf eval` for a dataset, sequence, model and output.
    pub fn new(data: &Path, seq: &str, model: &Path, out: &Path) -> EvalOptions {
        EvalOptions {
            data: data.to_path_buf(),
            seq: seq.to_string(),
            model: model.to_path_buf(),
            int8: None,
            calib: Vec::new(),
            calib_frames: None,
            estimator: Ranges::recommended(),
            rounding: Rounding::Optimized,
            equalize: Some(EqualizeOptions::recommended()),
            precisions: EvalPrecision::ALL.to_vec(),
            frames: None,
            out: out.to_path_buf(),
            pictures: true,
            extra_notes: Vec::new(),
            reference: false,
            parallel: false,
        }
    }
}

/// Progress of an evaluation, for a progress bar.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// A calibration frame ran (`done` frames so far).
    Calibrating {
        /// Sequence.
        seq: &'a str,
        /// Frame.
        frame: u32,
        /// Calibration frames run so far.
        done: usize,
    },
    /// The evaluation of `total` frames starts.
    Start {
        /// Frames to evaluate.
        total: usize,
    },
    /// Frame `frame` is done (`done` of the total).
    Frame {
        /// Frames done.
        done: usize,
        /// The frame number.
        frame: u32,
    },
}

/// How the int8 model of an evaluation was obtained.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Int8Source {
    /// A file (`--int8`).
    File(PathBuf),
    /// Quantized on the fly from the f32 model.
    Quantized {
        /// Calibration sequences.
        sequences: Vec<String>,
        /// Calibration frames run.
        frames: usize,
    },
}

/// The result of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalOutcome {
    /// The report (also written as JSON and Markdown).
    pub report: Report,
    /// `DIR/report.json`.
    pub json: PathBuf,
    /// `DIR/report.md`.
    pub markdown: PathBuf,
    /// The terminal table.
    pub table: String,
    /// Every picture written.
    pub pictures: Vec<PathBuf>,
    /// Prediction files written (submission layout).
    pub predictions: usize,
    /// Where int8 came from (`None` when int8 was not run).
    pub int8: Option<Int8Source>,
}

/// One column of the report (a precision, or the float reference) and what is accumulated
/// for it frame by frame.
struct Column {
    name: &'static str,
    acc: PrecisionAccumulator,
    /// This frame's labels at 1:1.
    labels: Vec<u8>,
    /// The previous frame's labels at 1:1.
    prev: Vec<u8>,
    /// Inference time per frame, ms.
    times: Vec<f64>,
}

/// What scoring a frame needs besides a column's labels.
struct FrameCtx<'c> {
    stem: &'c str,
    seq: &'c str,
    truth: Option<&'c truth::FrameTruth>,
    fov: &'c [u32],
    /// The consistency warp (1:1) from the previous frame; `None` on the first frame.
    warp: Option<&'c [u32]>,
    out: &'c Path,
}

impl Column {
    fn new(name: &'static str) -> Column {
        Column {
            name,
            acc: PrecisionAccumulator::new(name),
            labels: vec![0u8; FULL_LEN],
            prev: vec![0u8; FULL_LEN],
            times: Vec::new(),
        }
    }

    /// Scores this frame's labels: ground truth, consistency with the previous frame,
    /// agreement with `f32` (the core f32 labels; `None` for f32 itself); writes the
    /// submission file.
    fn score(&mut self, c: &FrameCtx<'_>, f32: Option<&[u8]>) -> Result<(), EvalError> {
        let merr = |what: &'static str, source: MetricsError| EvalError::Metrics {
            what,
            frame: c.stem.to_string(),
            source,
        };
        let fov = Mask::IncludePixels(c.fov);
        if let Some(reference) = f32 {
            let mut all = ConfusionMatrix::new();
            all.accumulate(&self.labels, reference, &[])
                .map_err(|e| merr("agreement", e))?;
            let mut in_fov = ConfusionMatrix::new();
            in_fov
                .accumulate(&self.labels, reference, &[fov])
                .map_err(|e| merr("agreement", e))?;
            self.acc.add_agreement(BASE, &all, &in_fov);
        }
        if let Some(t) = c.truth {
            self.acc.add_frame(
                c.stem,
                &self.labels,
                &t.classes,
                fov,
                &[],
                self.times.last().copied(),
            )?;
        }
        if let Some(w) = c.warp {
            let mut cm = ConfusionMatrix::new();
            accumulate_consistency(&mut cm, &self.labels, &self.prev, w, &[fov])
                .map_err(|e| merr("consistency", e))?;
            self.acc.add_consistency(&cm, CONSISTENCY_REGION);
        }
        write_submission(c.out, self.name, c.seq, c.stem, &self.labels, 1)?;
        Ok(())
    }

    /// This frame becomes the previous one.
    fn advance(&mut self) {
        std::mem::swap(&mut self.labels, &mut self.prev);
    }

    /// The finished report, with the median time over every frame run.
    fn finish(self, sqnr: Vec<LayerSqnr>) -> PrecisionReport {
        let mut pr = self.acc.finish(sqnr);
        pr.time_ms_median = median(&self.times);
        pr
    }
}

/// One precision's engine, its column and its activations.
struct Runner<'m, 'a> {
    prec: EvalPrecision,
    engine: Engine<'m, 'a>,
    capture: Capture,
    sqnr: SqnrAccumulator,
    /// Agreement with f32 by the f32 top-2 margin (unused for f32 itself).
    margins: margin::MarginAccumulator,
    col: Column,
}

impl Runner<'_, '_> {
    /// Steps the engine on one frame (activations captured, time recorded without the capture's
    /// own time) and brings its labels to 1:1.
    fn step(&mut self, inputs: &FrameInputs<'_>, seq: &str, stem: &str) -> Result<(), EvalError> {
        let prec = self.prec.name();
        let eerr = |err| EvalError::Engine {
            precision: prec,
            seq: seq.to_string(),
            frame: stem.to_string(),
            err,
        };
        self.capture.begin();
        let t0 = Instant::now();
        self.engine
            .step_probed(inputs, &mut self.capture)
            .map_err(eerr)?;
        let dt = t0.elapsed().saturating_sub(self.capture.spent);
        self.col.times.push(dt.as_secs_f64() * 1e3);
        self.engine.labels_full(&mut self.col.labels).map_err(eerr)
    }
}

/// The precisions to run, f32 first, without repeats.
fn precision_list(asked: &[EvalPrecision]) -> Vec<EvalPrecision> {
    EvalPrecision::ALL
        .into_iter()
        .filter(|p| *p == EvalPrecision::F32 || asked.contains(p))
        .collect()
}

/// The int8 model: the `--int8` file, or `model` quantized on the calibration sequences.
fn int8_model(
    opts: &EvalOptions,
    data: &Dataset,
    model: &ModelFile<'_>,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<(AlignedModelBytes, Int8Source), EvalError> {
    if let Some(p) = &opts.int8 {
        return Ok((
            load_int8(p, model.config(), &opts.model)?,
            Int8Source::File(p.clone()),
        ));
    }
    let seqs: Vec<String> = if opts.calib.is_empty() {
        DEFAULT_CALIB
            .iter()
            .filter(|s| data.sequence(s).is_ok())
            .map(|s| s.to_string())
            .collect()
    } else {
        opts.calib.clone()
    };
    if seqs.is_empty() {
        return Err(EvalError::NoCalibration {
            root: opts.data.clone(),
            tried: DEFAULT_CALIB.iter().map(|s| s.to_string()).collect(),
        });
    }
    let mut done = 0usize;
    let q = quantize_in_memory(
        model,
        data,
        &seqs,
        opts.calib_frames,
        &opts.estimator,
        opts.rounding,
        opts.equalize.as_ref(),
        |s, f| {
            done += 1;
            progress(Progress::Calibrating {
                seq: s,
                frame: f,
                done,
            });
        },
    )?;
    Ok((
        AlignedModelBytes::from_slice(&q.file),
        Int8Source::Quantized {
            sequences: seqs,
            frames: q.frames,
        },
    ))
}

/// The 1:1 FoV table of the sequence's camera (image-space pixel or `NO_PIXEL` per voxel).
fn fov_full(seq: &SequenceInputs, img_div: usize) -> Result<Vec<u32>, EvalError> {
    let mut pix = vec![NO_PIXEL; FULL_LEN];
    let mut depth = vec![0u16; FULL_LEN];
    fov::voxel_pixel_table(&seq.camera, &Grid::full(), img_div, &mut pix, &mut depth).map_err(
        |e| EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("FoV table: {e:?}"),
        },
    )?;
    Ok(pix)
}

/// The consistency warp at 1:1 from frame t-1 (`prev`) to frame t (`cur`): previous-grid voxel
/// per current voxel, `OUTSIDE` where it leaves the previous grid or the previous FoV.
fn consistency_warp(
    seq: &SequenceInputs,
    prev: &Rigid,
    cur: &Rigid,
    fov: &[u32],
    out: &mut [u32],
) -> Result<(), EvalError> {
    warp::warp_map(&Grid::full(), &cur_to_prev(prev, cur), out).map_err(|e| {
        EvalError::Geometry {
            seq: seq.name.clone(),
            what: format!("warp map: {e:?}"),
        }
    })?;
    for w in out.iter_mut() {
        if *w != OUTSIDE && fov.get(*w as usize).is_none_or(|&p| p == NO_PIXEL) {
            *w = OUTSIDE;
        }
    }
    Ok(())
}

#[cfg(feature = "train")]
fn float_reference(
    model: &Path,
    cfg: &slcf_core::config::Config,
    seq: &SequenceInputs,
) -> Result<reference::Reference, EvalError> {
    reference::Reference::new(model, cfg, &seq.camera)
}

#[cfg(not(feature = "train"))]
fn float_reference(
    _: &Path,
    _: &slcf_core::config::Config,
    _: &SequenceInputs,
) -> Result<NoFloatReference, EvalError> {
    Err(EvalError::NoReference)
}

/// Stands in for `reference::Reference` in builds without the `train` feature (never built).
#[cfg(not(feature = "train"))]
enum NoFloatReference {}

#[cfg(not(feature = "train"))]
impl NoFloatReference {
    fn step(&mut self, _: &crate::frames::FrameData, _: bool) -> Result<Vec<u8>, EvalError> {
        match *self {}
    }
}

/// Parses model bytes made in memory (a failure is a bug of the conversion, reported).
fn parse_opt<'b>(
    b: &'b Option<AlignedModelBytes>,
    what: &'static str,
) -> Result<Option<ModelFile<'b>>, EvalError> {
    b.as_ref()
        .map(|b| {
            ModelFile::parse(b.as_bytes()).map_err(|e| EvalError::Convert {
                what,
                why: format!("{e:?}"),
            })
        })
        .transpose()
}

/// Runs the evaluation of `opts`, writes everything under `opts.out` and returns the report.
pub fn evaluate(
    opts: &EvalOptions,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<EvalOutcome, EvalError> {
    let data = Dataset::open(&opts.data)?;
    let seq = SequenceInputs::open(&data, &opts.seq)?;
    let mut frames = seq.frames.clone();
    let mut limit = String::new();
    if let Some(n) = opts.frames {
        if n < frames.len() {
            frames.truncate(n);
            limit = format!(", limited by --frames {n}");
        }
    }
    if frames.len() < 2 {
        return Err(EvalError::TooFewFrames {
            seq: seq.name.clone(),
            frames: frames.len(),
            limit,
        });
    }
    let precisions = precision_list(&opts.precisions);

    // Models: f32 as given, f16 converted, int8 from file or quantized.
    let f32_bytes = load_float(&opts.model)?;
    let f32_model =
        ModelFile::parse(f32_bytes.as_bytes()).map_err(|e| ModelIoError::parse(&opts.model, e))?;
    let cfg = *f32_model.config();
    let f16_bytes = match precisions.contains(&EvalPrecision::F16) {
        true => Some(AlignedModelBytes::from_slice(&f16_model(&f32_model)?)),
        false => None,
    };
    let (int8_bytes, int8_source) = match precisions.contains(&EvalPrecision::Int8) {
        true => {
            let (b, s) = int8_model(opts, &data, &f32_model, progress)?;
            (Some(b), Some(s))
        }
        false => (None, None),
    };
    let f16_file = parse_opt(&f16_bytes, "f16 model")?;
    let int8_file = parse_opt(&int8_bytes, "int8 model")?;
    let mut files: Vec<(EvalPrecision, &ModelFile<'_>)> = vec![(EvalPrecision::F32, &f32_model)];
    if let Some(m) = &f16_file {
        files.push((EvalPrecision::F16, m));
    }
    if let Some(m) = &int8_file {
        files.push((EvalPrecision::Int8, m));
    }

    // Engines, one arena each.
    let mut arenas: Vec<Vec<u8>> = files
        .iter()
        .map(|(_, m)| vec![0u8; arena_len(m.config())])
        .collect();
    let compare = files.len() > 1;
    let mut runners: Vec<Runner<'_, '_>> = Vec::new();
    for ((prec, m), arena) in files.iter().zip(arenas.iter_mut()) {
        let engine = Engine::new(m, arena, &seq.camera).map_err(|err| EvalError::Engine {
            precision: prec.name(),
            seq: seq.name.clone(),
            frame: "setup".into(),
            err,
        })?;
        runners.push(Runner {
            prec: *prec,
            engine,
            capture: Capture::new(compare),
            sqnr: SqnrAccumulator::for_model(m).map_err(|e| EvalError::Equalization {
                precision: prec.name(),
                why: e.to_string(),
            })?,
            margins: margin::MarginAccumulator::default(),
            col: Column::new(prec.name()),
        });
    }
    let mut reference = match opts.reference {
        true => Some((
            float_reference(&opts.model, &cfg, &seq)?,
            Column::new(FLOAT_REFERENCE),
        )),
        false => None,
    };
    let l1_grid = Grid::new(cfg.grid_scale(0)).map_err(|e| EvalError::Geometry {
        seq: seq.name.clone(),
        what: format!("L1 grid: {e:?}"),
    })?;

    let fov = fov_full(&seq, cfg.img_div as usize)?;
    let fov_cols = column_mask_pixels(&fov, FULL)?;
    let gt_kind = truth::kind_for(seq.sequence(), &frames);
    let pic_dir = opts.out.join("pictures");
    if opts.pictures {
        std::fs::create_dir_all(&pic_dir).map_err(|source| ReportError::Io {
            path: pic_dir.clone(),
            source,
        })?;
    }
    let mut pictures = Vec::new();
    let mut predictions = 0usize;
    let mut warp_buf = vec![OUTSIDE; FULL_LEN];
    let (mut hd_buf, mut margin_l1) = (Vec::new(), Vec::new());
    let mut margin_full = vec![0f32; FULL_LEN];
    let mut prev_pose: Option<Rigid> = None;
    let mut scored = Vec::new();
    let mut invalid_real = Vec::new();
    let mut invalid_computed = Vec::new();
    let mut scans = Vec::new();
    let img = cfg.image();

    progress(Progress::Start {
        total: frames.len(),
    });
    for (i, &f) in frames.iter().enumerate() {
        let stem = frame_stem(f);
        let fd = seq.load(&cfg, f)?;
        let inputs = fd.inputs(i == 0);
        if opts.parallel {
            let done: Vec<Result<(), EvalError>> = std::thread::scope(|sc| {
                let handles: Vec<_> = runners
                    .iter_mut()
                    .map(|r| sc.spawn(|| r.step(&inputs, &seq.name, &stem)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| {
                        h.join()
                            .unwrap_or_else(|_| Err(EvalError::Worker(format!("frame {stem}"))))
                    })
                    .collect()
            });
            done.into_iter().collect::<Result<Vec<()>, _>>()?;
        } else {
            for r in runners.iter_mut() {
                r.step(&inputs, &seq.name, &stem)?;
            }
        }
        if let Some((net, col)) = reference.as_mut() {
            let t0 = Instant::now();
            let l1 = net.step(&fd, i == 0)?;
            col.times.push(t0.elapsed().as_secs_f64() * 1e3);
            upsample_nearest(&l1_grid, &l1, &Grid::full(), &mut col.labels)
                .map_err(|e| EvalError::Reference(format!("frame {stem}: labels to 1:1: {e:?}")))?;
        }
        let truth = truth::load(seq.sequence(), f, gt_kind)?;
        if let Some(t) = &truth {
            scored.push(f);
            match t.invalid {
                Some(InvalidSource::Real) => invalid_real.push(f),
                Some(InvalidSource::Computed) => invalid_computed.push(f),
                None => {}
            }
            scans.push(t.scans);
        }
        if let Some(prev) = &prev_pose {
            consistency_warp(&seq, prev, &fd.pose, &fov, &mut warp_buf)?;
        }
        let ctx = FrameCtx {
            stem: &stem,
            seq: &seq.name,
            truth: truth.as_ref(),
            fov: &fov,
            warp: prev_pose.is_some().then_some(warp_buf.as_slice()),
            out: &opts.out,
        };
        let Some((first, rest)) = runners.split_first_mut() else {
            break;
        };
        if !rest.is_empty() {
            // The f32 model's top-2 class margins from its hd activation, carried to 1:1.
            let merr = |source| EvalError::Margin {
                frame: stem.clone(),
                source,
            };
            // Not captured: `hd_buf` stays empty and the length check below names it.
            first.capture.last_real(ActId::Hd, &mut hd_buf);
            margin_l1.resize(l1_grid.len(), 0.0);
            margin::top2_margins(&f32_model, &hd_buf, &mut margin_l1).map_err(merr)?;
            upsample_nearest(&l1_grid, &margin_l1, &Grid::full(), &mut margin_full).map_err(
                |e| EvalError::Geometry {
                    seq: seq.name.clone(),
                    what: format!("margins to 1:1: {e:?}"),
                },
            )?;
        }
        first.col.score(&ctx, None)?;
        for r in rest.iter_mut() {
            r.sqnr
                .add(&first.capture, &r.capture)
                .map_err(|m| EvalError::Activation {
                    precision: r.prec.name(),
                    act: m.act.name(),
                    reference: m.reference,
                    other: m.other,
                })?;
            r.col.score(&ctx, Some(&first.col.labels))?;
            r.margins
                .add(&margin_full, &first.col.labels, &r.col.labels, &fov);
        }
        if let Some((_, col)) = reference.as_mut() {
            col.score(&ctx, Some(&first.col.labels))?;
        }
        predictions += runners.len() + usize::from(reference.is_some());
        if opts.pictures {
            let gt = truth.as_ref().map(|t| t.classes.as_slice());
            let f32_labels = runners
                .first()
                .map(|r| r.col.labels.as_slice())
                .unwrap_or(&[]);
            let mut cols: Vec<&Column> = runners.iter().map(|r| &r.col).collect();
            if let Some((_, col)) = reference.as_ref() {
                cols.push(col);
            }
            for col in cols {
                let p = pic_dir.join(format!("{stem}_{}.png", col.name));
                let against = (col.name != BASE).then_some(f32_labels);
                pictures.push(figures::frame_panel(
                    &p,
                    col.name,
                    &col.labels,
                    gt,
                    gt_kind.label(),
                    against,
                    &fov_cols,
                )?);
            }
            let p = pic_dir.join(format!("{stem}_input.png"));
            pictures.push(figures::input_overlay(&p, &fd, img.w, img.h)?);
        }
        for r in runners.iter_mut() {
            r.col.advance();
        }
        if let Some((_, col)) = reference.as_mut() {
            col.advance();
        }
        prev_pose = Some(fd.pose);
        progress(Progress::Frame {
            done: i + 1,
            frame: f,
        });
    }

    // The report.
    let mut reports: Vec<PrecisionReport> = Vec::new();
    for r in runners {
        let sqnr = if r.prec == EvalPrecision::F32 {
            Vec::new()
        } else {
            r.sqnr.finish()
        };
        if opts.pictures && !sqnr.is_empty() {
            let p = pic_dir.join(format!("sqnr_{}.png", r.prec.name()));
            let title = format!("{} vs f32 SQNR (dB)", r.prec.name());
            pictures.push(figures::sqnr_chart(&p, &title, &sqnr)?);
        }
        let mut pr = r.col.finish(sqnr);
        if r.prec != EvalPrecision::F32 {
            pr.agreement_by_margin = r.margins.finish();
            if opts.pictures {
                let p = pic_dir.join(format!("margin_{}.png", r.prec.name()));
                let title = format!("{} agreement by f32 top-2 margin", r.prec.name());
                pictures.push(figures::margin_chart(&p, &title, &pr.agreement_by_margin)?);
            }
        }
        reports.push(pr);
    }
    if let Some((_, col)) = reference {
        reports.push(col.finish(Vec::new()));
    }
    let mut report = Report::new(&seq.name, &opts.model.display().to_string(), gt_kind, 1);
    report.precisions = reports;
    report.notes = notes(
        gt_kind,
        &frames,
        &scored,
        &invalid_real,
        &invalid_computed,
        &scans,
        int8_source.as_ref(),
        &precisions,
        opts.reference,
        opts.parallel,
    );
    if let Some(m) = &int8_file {
        if slcf_core::config::LAYERS
            .iter()
            .any(|&l| m.equalization(l).is_some())
        {
            report.notes.push(
                "The int8 model was quantized from a cross-layer-equalized copy of the float model \
                 (the same function, channels rescaled; its `L.eq` factors): the int8 activations \
                 are divided by those factors before the per-layer SQNR against f32."
                    .to_string(),
            );
        }
    }
    report.notes.extend(opts.extra_notes.iter().cloned());
    let (json, markdown, table) = report.write_all(&opts.out)?;
    Ok(EvalOutcome {
        report,
        json,
        markdown,
        table,
        pictures,
        predictions,
        int8: int8_source,
    })
}

fn list(frames: &[u32]) -> String {
    if frames.is_empty() {
        return "none".into();
    }
    frames
        .iter()
        .map(|f| frame_stem(*f))
        .collect::<Vec<_>>()
        .join(", ")
}

#[allow(clippy::too_many_arguments)]
fn notes(
    kind: GtKind,
    frames: &[u32],
    scored: &[u32],
    real: &[u32],
    computed: &[u32],
    scans: &[usize],
    int8: Option<&Int8Source>,
    precisions: &[EvalPrecision],
    reference: bool,
    parallel: bool,
) -> Vec<String> {
    let mut n = Vec::new();
    n.push(format!(
        "Frames run in order: {} ({}).",
        frames.len(),
        list(frames)
    ));
    match kind {
        GtKind::Official => n.push(format!(
            "Ground truth: official voxels/*.label; frames scored: {} (frames without a .label were run \
             for the recurrent state but not scored); invalid mask from the frame's .invalid where present ({}).",
            list(scored),
            list(real)
        )),
        GtKind::Accumulated => {
            let (lo, hi) = (scans.iter().min().copied().unwrap_or(0), scans.iter().max().copied().unwrap_or(0));
            n.push(format!(
                "Ground truth: accumulated-GT, built from the labelled scans of each frame and the \
                 following ones present (official horizon 70; {lo}..={hi} scans per frame here), so it is \
                 sparser than the official labels; not official figures. Invalid mask: the frame's real \
                 .invalid for {}; computed from the accumulated scans for {}.",
                list(real),
                list(computed)
            ));
        }
    }
    n.push(
        "All scores on the 1:1 grid (256x256x32): L1 labels (1:2) upsampled by nearest neighbour; \
         FoV = voxels whose centre projects into the 1220x370 crop with positive depth."
            .into(),
    );
    n.push(format!("Temporal consistency: prediction t against prediction t-1 warped into t's grid (nearest voxel, pull), in the {CONSISTENCY_REGION}."));
    if precisions.len() > 1 {
        n.push("Agreement and SQNR are against f32 (always run as the reference). SQNR: per activation tensor, signal and error energies summed over all frames, each engine carrying its own recurrent state.".into());
    }
    if precisions.contains(&EvalPrecision::F16) {
        n.push("f16: converted from the f32 model in memory (weights rounded to f16, biases and initial states f32; activations stored as f16).".into());
    }
    match int8 {
        Some(Int8Source::File(p)) => n.push(format!("int8: the file {}.", p.display())),
        Some(Int8Source::Quantized { sequences, frames }) => n.push(format!(
            "int8: quantized on the fly from the f32 model, calibrated on sequences {} ({frames} frames, in order, hidden state carried).",
            sequences.join(", ")
        )),
        None => {}
    }
    n.push(format!(
        "Time per frame: median wall time of Engine::step on this machine, one thread per engine, \
         activation-probe time excluded; the engines ran {}.",
        if parallel {
            "concurrently (each timing includes the contention for cores and memory)"
        } else {
            "one after another"
        }
    ));
    if !reference {
        n.push("The float reference of the training framework (burn) is not included in this report (`--reference` adds it).".into());
    } else {
        n.push(format!("{FLOAT_REFERENCE}: the training framework's (burn, CPU) float forward pass of the f32 model on the same inputs, its own recurrent state; its agreement with f32 checks the core engine's graph; its time is burn's."));
    }
    n
}
