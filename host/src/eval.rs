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
mod pass;
pub mod probe;
#[cfg(feature = "train")]
pub mod reference;
pub mod truth;

pub use models::{config_differences, f16_model, in_memory, load_float, load_int8};
pub use probe::{Capture, SizeMismatch, SqnrAccumulator};

use pass::{Column, Pass, Runner};

use std::path::{Path, PathBuf};

use slcf_core::config::Precision;
use slcf_core::graph::EngineError;
use slcf_core::metrics::MetricsError;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;

use crate::frames::{FrameError, SequenceInputs};
use crate::gt::GtError;
use crate::kitti::dataset::frame_stem;
use crate::kitti::{Dataset, KittiError};
use crate::model_io::{LoadedModel, ModelIoError};
use crate::pictures::PictureError;
use crate::quantize::{quantize_in_memory, EqualizeOptions, QuantizeError, Ranges, Rounding};
use crate::report::{GtKind, PrecisionReport, Report, ReportError};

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
) -> Result<(LoadedModel, Int8Source), EvalError> {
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
        in_memory(&opts.model, &q.file, "int8 model")?,
        Int8Source::Quantized {
            sequences: seqs,
            frames: q.frames,
        },
    ))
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

/// The float reference's forward (the training framework's; `train` feature).
#[cfg(feature = "train")]
type FloatReference = reference::Reference;
/// Without the `train` feature there is no float reference.
#[cfg(not(feature = "train"))]
type FloatReference = NoFloatReference;

/// The models one evaluation runs: f32 as given, f16 converted in memory, int8 from its file
/// or quantized on the fly.
struct Models {
    f32: LoadedModel,
    f16: Option<LoadedModel>,
    int8: Option<(LoadedModel, Int8Source)>,
}

impl Models {
    /// Loads (or makes) the model of every precision in `precisions`.
    fn load(
        opts: &EvalOptions,
        data: &Dataset,
        precisions: &[EvalPrecision],
        progress: &mut dyn FnMut(Progress<'_>),
    ) -> Result<Models, EvalError> {
        let f32 = load_float(&opts.model)?;
        let f16 = match precisions.contains(&EvalPrecision::F16) {
            true => Some(in_memory(
                &opts.model,
                &f16_model(f32.file())?,
                "f16 model",
            )?),
            false => None,
        };
        let int8 = match precisions.contains(&EvalPrecision::Int8) {
            true => Some(int8_model(opts, data, f32.file(), progress)?),
            false => None,
        };
        Ok(Models { f32, f16, int8 })
    }

    /// The parsed files, f32 first (the order of the report's columns).
    fn files(&self) -> Vec<(EvalPrecision, &ModelFile<'_>)> {
        let mut files = vec![(EvalPrecision::F32, self.f32.file())];
        if let Some(m) = &self.f16 {
            files.push((EvalPrecision::F16, m.file()));
        }
        if let Some((m, _)) = &self.int8 {
            files.push((EvalPrecision::Int8, m.file()));
        }
        files
    }
}

/// The frames to run: the sequence's, cut to `--frames`; at least two.
fn frame_list(opts: &EvalOptions, seq: &SequenceInputs) -> Result<Vec<u32>, EvalError> {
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
    Ok(frames)
}

/// Runs the evaluation of `opts`, writes everything under `opts.out` and returns the report.
///
/// Stages: the models (f32, f16, int8), one engine per precision, one pass over the frames in
/// order (module `eval::pass`), the per-precision reports with their charts, the report files.
pub fn evaluate(
    opts: &EvalOptions,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<EvalOutcome, EvalError> {
    let data = Dataset::open(&opts.data)?;
    let seq = SequenceInputs::open(&data, &opts.seq)?;
    let frames = frame_list(opts, &seq)?;
    let precisions = precision_list(&opts.precisions);
    let models = Models::load(opts, &data, &precisions, progress)?;
    let cfg = *models.f32.file().config();

    // Engines, one arena each.
    let files = models.files();
    let mut arenas: Vec<Vec<u8>> = files
        .iter()
        .map(|(_, m)| vec![0u8; arena_len(m.config())])
        .collect();
    let compare = files.len() > 1;
    let mut runners = Vec::new();
    for ((prec, m), arena) in files.iter().zip(arenas.iter_mut()) {
        runners.push(Runner::new(*prec, m, arena, &seq, compare)?);
    }
    let mut reference = match opts.reference {
        true => Some((
            float_reference(&opts.model, &cfg, &seq)?,
            Column::new(FLOAT_REFERENCE),
        )),
        false => None,
    };

    let mut pass = Pass::new(opts, &seq, &cfg, &frames)?;
    progress(Progress::Start {
        total: frames.len(),
    });
    for (i, &f) in frames.iter().enumerate() {
        let f32_model = models.f32.file();
        pass.frame(
            i,
            f,
            &seq,
            &cfg,
            &mut runners,
            reference.as_mut(),
            f32_model,
        )?;
        progress(Progress::Frame {
            done: i + 1,
            frame: f,
        });
    }

    let mut pictures = std::mem::take(&mut pass.pictures);
    let reports = finish_reports(runners, reference, opts, pass.pic_dir(), &mut pictures)?;
    let int8_source = models.int8.as_ref().map(|(_, s)| s.clone());
    let mut report = Report::new(
        &seq.name,
        &opts.model.display().to_string(),
        pass.gt_kind,
        1,
    );
    report.precisions = reports;
    report.notes = notes(
        pass.gt_kind,
        &frames,
        &pass.scored,
        &pass.invalid_real,
        &pass.invalid_computed,
        &pass.scans,
        int8_source.as_ref(),
        &precisions,
        opts.reference,
        opts.parallel,
    );
    if let Some((m, _)) = &models.int8 {
        if slcf_core::config::LAYERS
            .iter()
            .any(|&l| m.file().equalization(l).is_some())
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
        predictions: pass.predictions,
        int8: int8_source,
    })
}

/// Each precision's report (SQNR against f32, agreement by margin) and its charts, then the
/// float reference's.
fn finish_reports(
    runners: Vec<Runner<'_, '_>>,
    reference: Option<(FloatReference, Column)>,
    opts: &EvalOptions,
    pic_dir: &Path,
    pictures: &mut Vec<PathBuf>,
) -> Result<Vec<PrecisionReport>, EvalError> {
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
    Ok(reports)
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
