//! The options of one training run (`slcf train`'s flags) and their checks.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use slcf_core::config::{Config, InitState, SLCF_S};

use super::error::TrainError;
use super::fast::OpSet;

/// Options of one training run (the `slcf train` flags).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainOptions {
    /// SemanticKITTI root (the directory holding `dataset/sequences`).
    pub data: PathBuf,
    /// Training sequences.
    pub train: Vec<String>,
    /// Validation sequences (may be empty).
    pub val: Vec<String>,
    /// Total number of steps.
    pub steps: u64,
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW (decoupled) weight decay.
    pub weight_decay: f64,
    /// Multiply the learning rate by `lr_decay` every `lr_decay_every` steps (0 = never).
    pub lr_decay_every: u64,
    /// Step-decay factor.
    pub lr_decay: f64,
    /// GDP Gaussian width in metres (the configuration's value when `None`).
    pub sigma: Option<f32>,
    /// Weight of the inter-frame consistency loss (0 = off).
    pub consistency: f32,
    /// Weight of the auxiliary 2D semantic loss on the lateral maps (0 = off, no head;
    /// [`aux_loss`](super::step::aux_loss)).
    pub aux2d: f32,
    /// Factor on the empty class's cross-entropy weight (1 = MonoScene's `1 / ln(count)`
    /// weights as they are): what the loss pays for an empty voxel called occupied.
    pub empty_weight: f32,
    /// Exponent on the class weights, `(1 / ln count)^P` before `empty_weight` (1 = MonoScene;
    /// [`class_weights`](super::loss::class_weights)).
    pub class_weight_power: f32,
    /// Burn-in: before the pair `(t-1, t)` of a step, run `k` earlier frames `t-1-k .. t-2`
    /// of its sequence forward without gradient, `k` uniform in `0..=min(burn_in, t-1)` (drawn
    /// from the step's RNG after the augmentation), and start frame `t-1` from their warped,
    /// detached state instead of the learned initial state. Inference carries the state over
    /// the whole sequence; a network only ever trained on pairs from the initial state drifts
    /// when it is carried longer (`tests/examples/state_drift.rs`). 0 = the paper's pairs.
    pub burn_in: usize,
    /// With a burn-in: the share of steps that still start from the initial state (drawn
    /// first; the others draw `k` in `1..=min(burn_in, t-1)`), so that the first frames of a
    /// sequence stay trained as often as without a burn-in. 0 = `k` uniform in `0..=` as above
    /// (no extra draw).
    pub burn_in_init: f32,
    /// Validate (and checkpoint) every this many steps (0 = only at the end).
    pub val_every: u64,
    /// Run directory: `log.jsonl`, `curve.png`, `ckpt/`, the exported model.
    pub out: PathBuf,
    /// Resume from `out/ckpt` when it exists.
    pub resume: bool,
    /// Seed of the initialisation, the pair order and the augmentation.
    pub seed: u64,
    /// Run on the GPU backend.
    pub gpu: bool,
    /// Use at most this many frames per sequence (the first ones; `None` = all).
    pub max_frames: Option<usize>,
    /// Cache directory for prepared frames.
    pub cache: PathBuf,
    /// The built-in configuration trained (SLCF-S or SLCF-T); `sigma`, `init` and the f32
    /// precision are applied on top of it ([`Self::config`]).
    pub base: Config,
    /// Learned initial state variant.
    pub init: InitState,
    /// Colour-jitter amplitude (brightness, contrast, saturation factors in `1 +- jitter`).
    pub jitter: f32,
    /// Random horizontal flip.
    pub flip: bool,
    /// Largest zoom of the image augmentation ([`Zoom::random`](super::frame::Zoom::random):
    /// scale log-uniform in `[1 / zoom, zoom]`, random offset); 1 = off.
    pub zoom: f32,
    /// No progress bar (logs only).
    pub quiet: bool,
    /// After training, fit one offset added to the empty class's bias (`cls.b[0]`) that
    /// maximizes the completion IoU on the training frames (see [`calibrate_empty_bias`](super::validate::calibrate_empty_bias)).
    pub calibrate_empty: bool,
    /// Stop after this many wall-clock seconds of training (then validate, checkpoint and export
    /// as at the last step); `None` = run all steps.
    pub max_secs: Option<f64>,
    /// Start from the weights of this float `.slcf` file instead of a random initialisation
    /// (fine-tuning, or continuing a run whose checkpoint is gone). Ignored when resuming from a
    /// checkpoint. The optimizer state starts fresh.
    pub init_from: Option<PathBuf>,
    /// Step number the run starts at when it starts from `init_from` (the learning-rate schedule
    /// and the pair order continue from there, as if the earlier run had gone on).
    pub start_step: u64,
    /// Quantization-aware training: an int8 `.slcf` whose activation ranges the fake-quantized
    /// forward uses ([`FakeQuant`](super::fake_quant::FakeQuant)). Each step then also runs the pair through that forward and
    /// adds `qat_weight * KL(float || fake-quant)` ([`agreement_kl`](super::loss::agreement_kl)), so that the float model
    /// learns to give the same labels with the int8 engine's rounding. Before each validation
    /// the ranges are re-calibrated for the current weights (`refresh_ranges`, which writes
    /// `out/model.int8.slcf`), and validation also reports the fake-quant vs float label
    /// agreement. `None` = plain float training.
    pub qat: Option<PathBuf>,
    /// Weight of the quantization agreement loss (with `qat`).
    pub qat_weight: f32,
    /// With `qat`: distil to this frozen float `.slcf` instead of fine-tuning the float model.
    /// Each step then runs the pair through this teacher (float, no gradient, its own carried
    /// state) and through the trained weights' fake-quantized forward (its own quantized state)
    /// only, and the loss is `qat_weight * KL(teacher || fake-quant)` alone: the trained weights
    /// become an int8-friendly copy of the teacher, whose int8 file (`refresh_ranges`, all
    /// calibration frames) is compared with the teacher's float labels at validation, while
    /// the teacher — the float reference users run — stays exactly as it is. Without a teacher
    /// the float model and its simulation share weights, and the agreement gradient moved the
    /// float model itself (session 7: towards "occupied"). Start the student from the same
    /// file (`init_from`).
    pub qat_teacher: Option<PathBuf>,
    /// With `qat_teacher`: the extra weight of the voxels the teacher or the student calls
    /// occupied in the
    /// distillation loss ([`distill_weights`](super::step::distill_weights)).
    pub qat_occupied_weight: f32,
    /// The implementation of the convs and the frame loss: the fast ops (default) or burn's own
    /// (`--ops burn`, the reference; also what `gpu` runs, as the fast ops are CPU kernels).
    #[serde(default)]
    pub ops: OpSet,
}

impl TrainOptions {
    /// Defaults for `data`, `out`: SLCF-S, lr 1e-4, weight decay 1e-4, decay x0.1 at 2/3 of
    /// the steps, no consistency loss, validation every 100 steps, per-channel initial state.
    pub fn new(data: PathBuf, out: PathBuf, steps: u64) -> Self {
        TrainOptions {
            data,
            train: vec![],
            val: vec![],
            steps,
            lr: 1e-4,
            weight_decay: 1e-4,
            lr_decay_every: 0,
            lr_decay: 0.1,
            sigma: None,
            consistency: 0.0,
            aux2d: 0.0,
            empty_weight: 1.0,
            class_weight_power: 1.0,
            burn_in: 0,
            burn_in_init: 0.0,
            val_every: 100,
            cache: PathBuf::from("target/slcf-cache"),
            out,
            resume: false,
            seed: 1,
            gpu: false,
            max_frames: None,
            base: SLCF_S,
            init: InitState::PerChannel,
            jitter: 0.2,
            flip: true,
            zoom: 1.0,
            quiet: false,
            max_secs: None,
            calibrate_empty: false,
            init_from: None,
            start_step: 0,
            qat: None,
            qat_weight: 1.0,
            qat_teacher: None,
            qat_occupied_weight: 4.0,
            ops: OpSet::Fast,
        }
    }

    /// The network configuration these options train: [`Self::base`] with `sigma` and `init` applied,
    /// f32 precision.
    pub fn config(&self) -> Config {
        let mut cfg = self.base;
        if let Some(s) = self.sigma {
            cfg.sigma_m = s;
        }
        cfg.init = self.init;
        cfg.precision = slcf_core::config::Precision::F32;
        cfg
    }

    /// Checks every option; the first bad one is a [`TrainError::BadArg`] naming its flag.
    pub(crate) fn validate(&self) -> Result<(), TrainError> {
        let bad = |arg, why: &str| {
            Err(TrainError::BadArg {
                arg,
                why: why.into(),
            })
        };
        if self.train.is_empty() {
            return bad("--train", "at least one training sequence is needed");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("--lr", "must be a positive number");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("--weight-decay", "must be >= 0");
        }
        if !(self.consistency.is_finite() && self.consistency >= 0.0) {
            return bad("--consistency", "must be >= 0");
        }
        if !(self.aux2d.is_finite() && self.aux2d >= 0.0) {
            return bad("--aux2d", "must be >= 0");
        }
        if !(self.empty_weight.is_finite() && self.empty_weight > 0.0) {
            return bad("--empty-weight", "must be a positive number");
        }
        if !(self.class_weight_power.is_finite() && (0.0..=8.0).contains(&self.class_weight_power))
        {
            return bad("--class-weight-power", "must be in 0..=8");
        }
        if !(self.qat_weight.is_finite() && self.qat_weight >= 0.0) {
            return bad("--qat-weight", "must be >= 0");
        }
        if !(self.qat_occupied_weight.is_finite() && self.qat_occupied_weight >= 0.0) {
            return bad("--qat-occupied-weight", "must be >= 0");
        }
        if self.qat_teacher.is_some() && self.qat.is_none() {
            return bad(
                "--qat-teacher",
                "needs --qat (the int8 file whose ranges the student is simulated with)",
            );
        }
        if !(self.burn_in_init.is_finite() && (0.0..=1.0).contains(&self.burn_in_init)) {
            return bad("--burn-in-init", "must be in 0..=1");
        }
        if !(self.jitter.is_finite() && (0.0..1.0).contains(&self.jitter)) {
            return bad("--jitter", "must be in 0..1");
        }
        if !(self.zoom.is_finite() && (1.0..=2.0).contains(&self.zoom)) {
            return bad("--zoom", "must be in 1..=2");
        }
        if self.start_step > 0 && self.init_from.is_none() {
            return bad(
                "--start-step",
                "needs --init-from (a random start is step 0)",
            );
        }
        if self.start_step >= self.steps && self.init_from.is_some() {
            return bad("--start-step", "must be below --steps");
        }
        if matches!(self.max_frames, Some(n) if n < 2) {
            return bad(
                "--max-frames",
                "must be at least 2 (a pair of consecutive frames)",
            );
        }
        self.config().validate().map_err(TrainError::Config)
    }
}
