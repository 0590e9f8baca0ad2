//! `slcf train`: train SLCF-S on SemanticKITTI sequences with burn, validate, checkpoint, export.
use std::path::PathBuf;

use clap::ValueEnum;

use crate::train::{train, TrainOptions};

/// Learned initial hidden state variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InitArg {
    /// One learned value per channel (broadcast over the grid).
    PerChannel,
    /// One learned value per channel and voxel.
    Full,
}

/// Which implementation the convolutions and the loss use (`--ops`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OpsArg {
    /// The fast hand-written ops (im2col + GEMM convs, the fused loss): the default.
    Fast,
    /// Burn's own operations throughout: the reference the fast ops are tested against.
    Burn,
}

/// Arguments of `slcf train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// SemanticKITTI root (holding dataset/sequences/).
    #[arg(long)]
    pub data: PathBuf,
    /// Training sequences, comma separated (default: every sequence under ROOT that is not a
    /// validation sequence).
    #[arg(long, value_delimiter = ',')]
    pub train: Vec<String>,
    /// Validation sequences, comma separated (empty: none).
    #[arg(long, value_delimiter = ',', default_value = "09")]
    pub val: Vec<String>,
    /// Number of training steps (one pair of consecutive frames each).
    #[arg(long, default_value_t = 20)]
    pub steps: u64,
    /// AdamW learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    pub weight_decay: f64,
    /// Step decay: multiply the learning rate by --lr-decay every this many steps (0 = never).
    #[arg(long, default_value_t = 0)]
    pub lr_decay_every: u64,
    /// Step-decay factor.
    #[arg(long, default_value_t = 0.1)]
    pub lr_decay: f64,
    /// The network configuration to train (its sizes; `--sigma` and `--init` apply on top).
    #[arg(long, value_enum, default_value_t = crate::cli::budget::ConfigName::SlcfS)]
    pub config: crate::cli::budget::ConfigName,
    /// GDP Gaussian width in metres (default: the configuration's 3.2 m).
    #[arg(long)]
    pub sigma: Option<f32>,
    /// Weight of the inter-frame consistency loss (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub consistency: f32,
    /// Weight of the auxiliary 2D semantic loss: a training-only linear head on the three
    /// lateral maps, trained against the LiDAR point labels projected into the image
    /// (0 = off; the head is never exported).
    #[arg(long, default_value_t = 0.0)]
    pub aux2d: f32,
    /// Factor on the empty class's cross-entropy weight (1 = MonoScene's class weights as
    /// they are; larger pays more for empty voxels called occupied: precision over recall).
    #[arg(long, default_value_t = 1.0)]
    pub empty_weight: f32,
    /// Exponent on MonoScene's class weights, `(1 / ln count)^P` (1 = as they are; larger
    /// pays rare classes more: the 19 semantic classes' weights span ~2x over kitti-mini at 1,
    /// ~8x at 3).
    #[arg(long, default_value_t = 1.0)]
    pub class_weight_power: f32,
    /// Run up to N earlier frames of the sequence (no gradient, a random count per step)
    /// before each training pair, so that the pair starts from a carried state as in
    /// inference instead of always from the learned initial state (0 = the paper's pairs).
    #[arg(long, default_value_t = 0)]
    pub burn_in: usize,
    /// With --burn-in: the share of steps that still start from the initial state (0..=1; 0 =
    /// the prefix length uniform in 0..=N).
    #[arg(long, default_value_t = 0.0)]
    pub burn_in_init: f32,
    /// Validate and checkpoint every N steps (0 = only at the end).
    #[arg(long, default_value_t = 100)]
    pub val_every: u64,
    /// Run directory (log.jsonl, curve.png, ckpt/, model.f32.slcf, model.f16.slcf).
    #[arg(long, default_value = "target/slcf-train")]
    pub out: PathBuf,
    /// Resume from OUT/ckpt if present.
    #[arg(long)]
    pub resume: bool,
    /// Seed (initialisation, pair order, augmentation).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Train on the GPU (needs a build with the `gpu` feature and a CUDA GPU).
    #[arg(long)]
    pub gpu: bool,
    /// Use only the first N frames of every sequence.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Cache directory of prepared frames.
    #[arg(long, default_value = "target/slcf-cache")]
    pub cache: PathBuf,
    /// Learned initial state variant.
    #[arg(long, value_enum, default_value_t = InitArg::PerChannel)]
    pub init: InitArg,
    /// Colour-jitter amplitude (0 = off).
    #[arg(long, default_value_t = 0.2)]
    pub jitter: f32,
    /// Largest zoom of the image augmentation: each step zooms the image (and the voxels'
    /// pixels with it) by a factor log-uniform in [1/Z, Z] about a random point (1 = off;
    /// docs/training.md, "Zoom augmentation").
    #[arg(long, default_value_t = 1.0)]
    pub zoom: f32,
    /// Disable the random horizontal flip.
    #[arg(long)]
    pub no_flip: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Stop training after this many minutes of wall-clock time (then validate and export).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Start from the weights of this float .slcf file (fine-tune / continue a run whose
    /// checkpoint is gone; fresh optimizer state). Ignored with --resume when a checkpoint exists.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// With --init-from: the step the run starts at (continues the lr schedule and pair order).
    #[arg(long, default_value_t = 0)]
    pub start_step: u64,
    /// The study-only options (feature `studies`): QAT, distillation, the empty-bias fit.
    #[cfg(feature = "studies")]
    #[command(flatten)]
    pub studies: StudyArgs,
    /// Implementation of the convs and the loss: `fast` (hand-written kernels inside burn's
    /// autodiff) or `burn` (burn's own ops, the reference; several times slower).
    #[arg(long, value_enum, default_value_t = OpsArg::Fast)]
    pub ops: OpsArg,
    /// Also copy the exported f32 model to this path.
    #[arg(long)]
    pub export: Option<PathBuf>,
}

/// Options of `slcf train` that belong to studies, not to the shipped recipe (cargo feature
/// `studies`): quantization-aware training and distillation (measured in models/README.md
/// "Quantization": neither reached the int8 agreement bar) and the post-hoc empty-bias fit
/// (measured and rejected).
#[cfg(feature = "studies")]
#[derive(clap::Args, Debug)]
pub struct StudyArgs {
    /// Quantization-aware training: an int8 .slcf (from `slcf quantize`) whose activation
    /// ranges the fake-quantized forward uses; each step adds --qat-weight x KL(float ||
    /// fake-quant) to the loss, and validation reports their label agreement.
    #[arg(long)]
    pub qat: Option<PathBuf>,
    /// With --qat: weight of the float / fake-quant agreement loss.
    #[arg(long, default_value_t = 1.0)]
    pub qat_weight: f32,
    /// With --qat: distil to this frozen float .slcf (the float reference, usually the
    /// --init-from file) instead of fine-tuning: the loss is --qat-weight x KL(teacher ||
    /// fake-quant student) alone, and out/model.int8.slcf (re-calibrated on all training frames
    /// before each validation) is the int8 file to ship beside the teacher.
    #[arg(long)]
    pub qat_teacher: Option<PathBuf>,
    /// With --qat-teacher: extra weight of the voxels the teacher or the student calls occupied (the loss
    /// weighs each L1 voxel by 0.1 + its share in the camera FoV, times 1 + this if occupied).
    #[arg(long, default_value_t = 4.0)]
    pub qat_occupied_weight: f32,
    /// After training, fit an offset of the empty-class bias that maximizes the completion IoU
    /// on the training frames (post-hoc calibration of the occupancy threshold).
    #[arg(long)]
    pub calibrate_empty: bool,
}

#[cfg(feature = "studies")]
impl StudyArgs {
    /// Copies the study options into `o`.
    fn apply(&self, o: &mut TrainOptions) {
        o.qat = self.qat.clone();
        o.qat_weight = self.qat_weight;
        o.qat_teacher = self.qat_teacher.clone();
        o.qat_occupied_weight = self.qat_occupied_weight;
        o.calibrate_empty = self.calibrate_empty;
    }
}

/// The sequences present under `root` other than the validation ones (the default
/// `--train`), in name order.
pub fn default_train(
    root: &std::path::Path,
    val: &[String],
) -> Result<Vec<String>, Box<dyn std::error::Error>> {
    let ds = crate::kitti::Dataset::open(root)?;
    let mut names: Vec<String> = ds
        .sequences()
        .iter()
        .map(|s| s.name().to_string())
        .filter(|n| !val.contains(n))
        .collect();
    names.sort();
    Ok(names)
}

/// Runs `slcf train`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let mut o = TrainOptions::new(a.data, a.out, a.steps);
    o.val = a.val.into_iter().filter(|s| !s.is_empty()).collect();
    o.train = a.train.into_iter().filter(|s| !s.is_empty()).collect();
    if o.train.is_empty() {
        o.train = default_train(&o.data, &o.val)?;
    }
    o.lr = a.lr;
    o.weight_decay = a.weight_decay;
    o.lr_decay_every = a.lr_decay_every;
    o.lr_decay = a.lr_decay;
    o.sigma = a.sigma;
    o.consistency = a.consistency;
    o.aux2d = a.aux2d;
    o.empty_weight = a.empty_weight;
    o.class_weight_power = a.class_weight_power;
    o.burn_in = a.burn_in;
    o.burn_in_init = a.burn_in_init;
    #[cfg(feature = "studies")]
    a.studies.apply(&mut o);
    o.ops = match a.ops {
        OpsArg::Fast => crate::train::fast::OpSet::Fast,
        OpsArg::Burn => crate::train::fast::OpSet::Burn,
    };
    o.val_every = a.val_every;
    o.resume = a.resume;
    o.seed = a.seed;
    o.gpu = a.gpu;
    o.max_frames = a.max_frames;
    o.cache = a.cache;
    o.base = a.config.config().0;
    o.init = match a.init {
        InitArg::PerChannel => slcf_core::config::InitState::PerChannel,
        InitArg::Full => slcf_core::config::InitState::Full,
    };
    o.jitter = a.jitter;
    o.flip = !a.no_flip;
    o.zoom = a.zoom;
    o.quiet = a.quiet;
    o.max_secs = a.max_minutes.map(|m| m * 60.0);
    o.init_from = a.init_from;
    o.start_step = a.start_step;
    let s = train(&o)?;
    let first = s.losses.first().map(|p| p.1).unwrap_or(f64::NAN);
    let last = s.losses.last().map(|p| p.1).unwrap_or(f64::NAN);
    let speed = if s.steps_run > 0 {
        format!(
            "{:.2} s/step, {:.1} GFLOP/step ({:.1} GFLOP/s, burn 0.22.1 flex)",
            s.secs_per_step,
            s.gflop_per_step,
            s.gflop_per_step / s.secs_per_step.max(1e-9)
        )
    } else {
        "no step run by this process (calibration/export only)".into()
    };
    println!(
        "trained {} steps in this run ({} in the loss history): loss {first:.4} -> {last:.4}; {speed}",
        s.steps_run,
        s.losses.len(),
    );
    for (name, fov, full) in &s.baselines {
        println!(
            "baseline {name}: FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2}",
            100.0 * fov.iou,
            100.0 * fov.miou,
            100.0 * full.iou,
            100.0 * full.miou
        );
    }
    if let Some(v) = s.val.last() {
        println!(
            "model after step {}: FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2} (accumulated-GT)",
            v.step,
            100.0 * v.fov.iou,
            100.0 * v.fov.miou,
            100.0 * v.full.iou,
            100.0 * v.full.miou
        );
    }
    println!("model: {}", s.model.display());
    if let Some(p) = a.export {
        std::fs::copy(&s.model, &p).map_err(|e| format!("{}: {e}", p.display()))?;
        println!("copied to {}", p.display());
    }
    Ok(())
}
