//! The training loop of `slcf train`.
//!
//! One step = one pair of consecutive frames `(t-1, t)` of a training sequence: frame `t-1`
//! starts from the learned initial hidden state, frame `t` from the warped hidden states of
//! `t-1`; the loss of both frames is back-propagated through both (backprop through time).
//! Loss per frame = class-weighted CE (ignore 255) + sem_scal + geo_scal (MonoScene, weights 1);
//! the step loss is the mean over the two frames plus `consistency * CE(frame t, warped argmax
//! of frame t-1)` in the overlap. AdamW, learning rate multiplied by `lr_decay` every
//! `lr_decay_every` steps.
//!
//! Determinism and exact resume: the pair order and the augmentation of step `s` come from an
//! RNG seeded with `(seed, s)`, so a checkpoint only needs the model, the optimizer state, the
//! step and the seed (stored in `state.json`); resuming reproduces the uninterrupted run.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Int, Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use slcf_core::config::{Config, InitState, SLCF_S};

use super::error::TrainError;
use super::eval::{EvalAcc, Scores};
use super::fake_quant::{Agreement, FakeQuant};
use super::fast::loss::LossTargets;
use super::fast::{loss_op, OpSet};
use super::frame::{frame_tensors, lateral_labels, Augment, PreparedFrame};
use super::loss::{
    agreement_kl, agreement_kl_weighted, class_weights, consistency, geo_scal, sem_scal,
    weighted_ce, Targets,
};
use super::net::{tensor_vec, SlcfNet};
use super::prepare::{load_sequences, warp_maps, Prepared};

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
    /// [`aux_loss`]).
    pub aux2d: f32,
    /// Factor on the empty class's cross-entropy weight (1 = MonoScene's `1 / ln(count)`
    /// weights as they are): what the loss pays for an empty voxel called occupied.
    pub empty_weight: f32,
    /// Exponent on the class weights, `(1 / ln count)^P` before `empty_weight` (1 = MonoScene;
    /// [`class_weights`]).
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
    /// Learned initial state variant.
    pub init: InitState,
    /// Colour-jitter amplitude (brightness, contrast, saturation factors in `1 +- jitter`).
    pub jitter: f32,
    /// Random horizontal flip.
    pub flip: bool,
    /// No progress bar (logs only).
    pub quiet: bool,
    /// After training, fit one offset added to the empty class's bias (`cls.b[0]`) that
    /// maximizes the completion IoU on the training frames (see [`calibrate_empty_bias`]).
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
    /// forward uses ([`FakeQuant`]). Each step then also runs the pair through that forward and
    /// adds `qat_weight * KL(float || fake-quant)` ([`agreement_kl`]), so that the float model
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
    /// distillation loss ([`distill_weights`]).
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
            init: InitState::PerChannel,
            jitter: 0.2,
            flip: true,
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

    /// The network configuration these options train: SLCF-S with `sigma` and `init` applied,
    /// f32 precision.
    pub fn config(&self) -> Config {
        let mut cfg = SLCF_S;
        if let Some(s) = self.sigma {
            cfg.sigma_m = s;
        }
        cfg.init = self.init;
        cfg.precision = slcf_core::config::Precision::F32;
        cfg
    }

    fn validate(&self) -> Result<(), TrainError> {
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
        if !(self.class_weight_power.is_finite() && (0.0..=8.0).contains(&self.class_weight_power)) {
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

/// One validation record.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ValRecord {
    /// Step after which it was measured.
    pub step: u64,
    /// In the camera FoV.
    pub fov: Scores,
    /// On the full grid.
    pub full: Scores,
}

/// The result of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    /// `(step, loss)` of every step of this process (and of the resumed history).
    pub losses: Vec<(u64, f64)>,
    /// Validation records.
    pub val: Vec<ValRecord>,
    /// Baselines on the validation frames: `(name, fov, full)`.
    pub baselines: Vec<(String, Scores, Scores)>,
    /// Training steps this process ran (0 for a resume that only calibrates and exports).
    pub steps_run: u64,
    /// Mean wall seconds per training step of this process (0 when `steps_run` is 0).
    pub secs_per_step: f64,
    /// Conv GFLOP per training step (2 frames, forward + backward = 3x forward, 2 flop/MAC).
    pub gflop_per_step: f64,
    /// The exported f32 model.
    pub model: PathBuf,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct CkptState {
    step: u64,
    seed: u64,
    config: Config,
    class_weight: Vec<f32>,
    losses: Vec<(u64, f64)>,
    val: Vec<ValRecord>,
    /// Offset applied to `cls.b[0]` by the calibration (None when not run).
    #[serde(default)]
    step_calibrated: Option<f32>,
}

/// Learning rate at `step` under step decay.
pub fn lr_at(o: &TrainOptions, step: u64) -> f64 {
    match step.checked_div(o.lr_decay_every) {
        Some(k) => o.lr * o.lr_decay.powi(k.min(i32::MAX as u64) as i32),
        None => o.lr,
    }
}

fn step_rng(seed: u64, step: u64) -> StdRng {
    StdRng::seed_from_u64(
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ step.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED69),
    )
}

/// The pair (index into the pair list) trained at `step`: a fresh permutation every epoch.
fn pair_at(seed: u64, step: u64, n: usize) -> usize {
    let epoch = step / n as u64;
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng =
        StdRng::seed_from_u64(seed ^ 0x5EED_0000 ^ epoch.wrapping_mul(0x2545_F491_4F6C_DD1D));
    perm.shuffle(&mut rng);
    perm[(step % n as u64) as usize]
}

/// The burn-in of one step (see [`TrainOptions::burn_in`] and
/// [`TrainOptions::burn_in_init`]): draws `k` from `rng` (nothing drawn when `burn_in` is 0),
/// runs frames
/// `first-k .. first-1` of `seq` from the initial state without keeping their graph, and returns
/// `k` with the warp maps from frame `first-1` to `first` and the detached hidden states to
/// warp (`None` when `k` is 0: the pair then starts from the initial state). A gap in the frame
/// numbers shortens the prefix to the frames after it.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn burn_in_state(
    params: (usize, f32),
    rng: &mut StdRng,
    net: &SlcfNet,
    cfg: &Config,
    seq: &[PreparedFrame],
    first: usize,
    aug: &Augment,
    device: &Device,
) -> (usize, Option<BurnInStart>) {
    let k = burn_in_len(params, rng, seq, first);
    let state = burn_in_run(net, None, cfg, seq, first, k, aug, device);
    let (m1, m2) = match (&state, first) {
        (Some(_), f) if f > 0 => warp_maps(cfg, &seq[f - 1], &seq[f]),
        _ => return (0, None),
    };
    (k, state.map(|h| (m1, m2, h)))
}

/// The burn-in length `k` of one step (see [`burn_in_state`]): drawn from `rng` (nothing drawn
/// when `burn_in` is 0), shortened to the consecutive frames before `first`.
fn burn_in_len(
    (burn_in, init_share): (usize, f32),
    rng: &mut StdRng,
    seq: &[PreparedFrame],
    first: usize,
) -> usize {
    if burn_in == 0 {
        return 0;
    }
    let mut k = if init_share > 0.0 {
        if rng.gen::<f32>() < init_share || first == 0 {
            0
        } else {
            rng.gen_range(1..=burn_in.min(first))
        }
    } else {
        rng.gen_range(0..=burn_in.min(first))
    };
    // Only a run of consecutive frames carries a state.
    while k > 0 && (first - k..first).any(|j| seq[j + 1].frame != seq[j].frame + 1) {
        k -= 1;
    }
    k
}

/// Runs frames `first-k .. first-1` of `seq` from the initial state without keeping their
/// graph (fake-quantized with `q`), and returns their detached hidden states, to be warped into
/// frame `first` (`None` when `k` is 0).
#[allow(clippy::too_many_arguments)]
fn burn_in_run(
    net: &SlcfNet,
    q: Option<&FakeQuant>,
    cfg: &Config,
    seq: &[PreparedFrame],
    first: usize,
    k: usize,
    aug: &Augment,
    device: &Device,
) -> Option<(Tensor<5>, Tensor<5>)> {
    let mut state: Option<(Tensor<5>, Tensor<5>)> = None;
    for j in first.checked_sub(k)?..first {
        let maps = (j > first - k).then(|| warp_maps(cfg, &seq[j - 1], &seq[j]));
        let t = frame_tensors(
            cfg,
            &seq[j],
            aug,
            maps.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
            device,
        );
        let out = net.forward_q(cfg, &t, state.take(), q);
        state = Some((out.h1.detach(), out.h2.detach()));
    }
    state
}

/// One distillation step's loss (see [`TrainOptions::qat_teacher`]): the pair `(fa, fb)`
/// through the frozen `teacher` (float, on the plain `device`) and through `net`'s
/// fake-quantized forward (on the autodiff device `ad`), each from its own burn-in state of
/// `k` earlier frames; returns the mean over both frames of `KL(teacher || fake-quant)`,
/// weighted per voxel by [`distill_weights`] with `occupied`.
#[allow(clippy::too_many_arguments)]
fn distill_kl(
    (teacher, net, fq, occupied): (&SlcfNet, &SlcfNet, &FakeQuant, f32),
    cfg: &Config,
    seq: &[PreparedFrame],
    i: usize,
    k: usize,
    aug: &Augment,
    (device, ad): (&Device, &Device),
) -> Tensor<1> {
    let (fa, fb) = (&seq[i - 1], &seq[i]);
    let (w1, w2) = warp_maps(cfg, fa, fb);
    let logits = |net: &SlcfNet, q: Option<&FakeQuant>, dev: &Device| {
        let start = burn_in_run(net, q, cfg, seq, i - 1, k, aug, dev);
        let start_maps = start.as_ref().map(|_| warp_maps(cfg, &seq[i - 2], fa));
        let ta = frame_tensors(
            cfg,
            fa,
            aug,
            start_maps
                .as_ref()
                .map(|(a, b)| (a.as_slice(), b.as_slice())),
            dev,
        );
        let tb = frame_tensors(cfg, fb, aug, Some((&w1, &w2)), dev);
        let oa = net.forward_q(cfg, &ta, start, q);
        let ob = net.forward_q(cfg, &tb, Some((oa.h1, oa.h2)), q);
        (oa.logits, ob.logits)
    };
    let (ta, tb) = logits(teacher, None, device);
    let (qa, qb) = logits(net, Some(fq), ad);
    let kl = |t: Tensor<5>, q: Tensor<5>, f: &PreparedFrame| {
        let student = argmax_labels(&q.clone().detach());
        let w = distill_weights(cfg, &f.fov_full, &argmax_labels(&t), &student, occupied);
        let n = w.len();
        let w = Tensor::<2>::from_data(TensorData::new(w, [1, n]), ad);
        let t = Tensor::<2>::from_data(logits2(&t).into_data(), ad);
        agreement_kl_weighted(t, logits2(&q), w)
    };
    (kl(ta, qa, fa) + kl(tb, qb, fb)).div_scalar(2.0)
}

/// The voxel weights (L1 grid, `[x][y][z]`) of the distillation loss on a frame whose 1:1 FoV
/// mask is `fov_full`: `(0.1 + the share of the voxel's 1:1 children in the camera FoV) *
/// (1 + occupied)` where the teacher's label `teacher` or the student's `student` (L1) is
/// not empty, else without the second factor. The agreement users are shown is measured in
/// the FoV, hardest on the occupied voxels; weighing the student's occupied voxels as well as
/// the teacher's keeps the extra weight from pushing near-empty voxels to "occupied" (with the
/// teacher's alone, the FoV agreement fell while the occupied one rose). Outside the FoV only
/// the carried state speaks, and a small weight keeps it from drifting.
pub fn distill_weights(
    cfg: &Config,
    fov_full: &[u8],
    teacher: &[u8],
    student: &[u8],
    occupied: f32,
) -> Vec<f32> {
    let g = cfg.grid(0);
    let s = cfg.grid_scale(0);
    let mut w = vec![0.1f32; g.len()];
    let share = 1.0 / (s * s * s) as f32;
    for x in 0..g.x * s {
        for y in 0..g.y * s {
            for z in 0..g.z * s {
                let full = (x * g.y * s + y) * g.z * s + z;
                if fov_full.get(full).is_some_and(|&f| f != 0) {
                    if let Some(v) = w.get_mut(((x / s) * g.y + y / s) * g.z + z / s) {
                        *v += share;
                    }
                }
            }
        }
    }
    for ((v, &t), &q) in w.iter_mut().zip(teacher).zip(student) {
        if t != 0 || q != 0 {
            *v *= 1.0 + occupied;
        }
    }
    w
}

fn logits2(out: &Tensor<5>) -> Tensor<2> {
    let [_, c, x, y, z] = out.dims();
    out.clone().reshape([c, x * y * z])
}

/// The training loss of one frame (weighted CE + sem_scal + geo_scal) of `logits` `[C, L]`
/// against the L1 `labels`: the fused op with [`OpSet::Fast`], burn's operations
/// ([`weighted_ce`], [`sem_scal`], [`geo_scal`]) with [`OpSet::Burn`].
pub fn frame_loss(
    ops: OpSet,
    logits: Tensor<2>,
    labels: &[u8],
    class_weight: &[f32],
    device: &Device,
) -> Tensor<1> {
    match ops {
        OpSet::Fast => loss_op::frame_loss(
            logits,
            std::sync::Arc::new(LossTargets {
                labels: labels.to_vec(),
                class_weight: class_weight.to_vec(),
            }),
        ),
        OpSet::Burn => {
            let t = Targets::new(labels, class_weight, device);
            weighted_ce(logits.clone(), &t) + sem_scal(logits.clone(), &t) + geo_scal(logits, &t)
        }
    }
}

/// The auxiliary 2D semantic loss of one frame (docs/training.md, "Auxiliary 2D loss"): the
/// mean over the three lateral maps of the class-weighted cross-entropy of the auxiliary
/// head's logits (`out.aux`) against the frame's pixel labels reduced to each map
/// ([`lateral_labels`], mirrored with the image under `flip`); cells without a labelled pixel
/// are ignored. `None` when the network has no head or a map's size does not match its labels.
pub fn aux_loss(
    cfg: &Config,
    out: &super::net::FrameOutput,
    f: &PreparedFrame,
    flip: bool,
    class_weight: &[f32],
    device: &Device,
) -> Option<Tensor<1>> {
    if out.aux.len() != 3 {
        return None;
    }
    let mut sum: Option<Tensor<1>> = None;
    for (s, logits) in out.aux.iter().enumerate() {
        let [_, c, h, w] = logits.dims();
        let labels = lateral_labels(cfg, f, s, flip);
        if labels.len() != h * w || c != class_weight.len() {
            return None;
        }
        let t = Targets::new(&labels, class_weight, device);
        let l = weighted_ce(logits.clone().reshape([c, h * w]), &t);
        sum = Some(match sum {
            None => l,
            Some(a) => a + l,
        });
    }
    sum.map(|t| t.div_scalar(3.0))
}

/// The task loss of one training pair and what the optional extra losses reuse.
pub struct PairLoss {
    /// Mean of the two frames' [`frame_loss`].
    pub loss: Tensor<1>,
    /// Inputs of frame `t-1` and `t`.
    pub ta: super::net::FrameTensors,
    /// Inputs of frame `t`.
    pub tb: super::net::FrameTensors,
    /// Output of frame `t-1`.
    pub oa: super::net::FrameOutput,
    /// Output of frame `t`.
    pub ob: super::net::FrameOutput,
    /// Logits `[C, L]` of frame `t-1`.
    pub la: Tensor<2>,
    /// Logits `[C, L]` of frame `t`.
    pub lb: Tensor<2>,
    /// Warp map of h1 from `t-1` to `t` (`u32::MAX` outside).
    pub w1: Vec<u32>,
    /// The burn-in state frame `t-1` started from (`None`: the learned initial state).
    pub start: Option<(Tensor<5>, Tensor<5>)>,
}

/// A burn-in's result for frame `t-1`: the warp maps (h1, h2) from the last burned frame and
/// the detached state to warp.
pub type BurnInStart = (Vec<u32>, Vec<u32>, (Tensor<5>, Tensor<5>));

/// One training pair `(fa, fb)` forward through `net` with the loss of both frames (what one
/// plain training step back-propagates): `fa` starts from `start` (a burn-in's warp maps and
/// state) or the initial state, `fb` from `fa`'s warped state. The convs and the loss use
/// `net`'s [`OpSet`].
pub fn pair_loss(
    net: &SlcfNet,
    cfg: &Config,
    (fa, fb): (&PreparedFrame, &PreparedFrame),
    aug: &Augment,
    start: Option<BurnInStart>,
    class_weight: &[f32],
    device: &Device,
) -> PairLoss {
    let (w1, w2) = warp_maps(cfg, fa, fb);
    let ta = match &start {
        Some((m1, m2, _)) => {
            frame_tensors(cfg, fa, aug, Some((m1.as_slice(), m2.as_slice())), device)
        }
        None => frame_tensors(cfg, fa, aug, None, device),
    };
    let tb = frame_tensors(cfg, fb, aug, Some((&w1, &w2)), device);
    let start = start.map(|(_, _, h)| h);
    let oa = net.forward(cfg, &ta, start.clone());
    let ob = net.forward(cfg, &tb, Some((oa.h1.clone(), oa.h2.clone())));
    let la = logits2(&oa.logits);
    let lb = logits2(&ob.logits);
    let ops = net.ops();
    let loss = (frame_loss(ops, la.clone(), &fa.labels_l1, class_weight, device)
        + frame_loss(ops, lb.clone(), &fb.labels_l1, class_weight, device))
    .div_scalar(2.0);
    PairLoss {
        loss,
        ta,
        tb,
        oa,
        ob,
        la,
        lb,
        w1,
        start,
    }
}

/// The labels of one frame's logits `[1, C, X, Y, Z]`: argmax over classes, flat `[c][x][y][z]`
/// order, as u8.
pub fn argmax_labels(logits: &Tensor<5>) -> Vec<u8> {
    let [_, c, x, y, z] = logits.dims();
    let a = logits
        .clone()
        .reshape([c, x * y * z])
        .argmax(0)
        .reshape([x * y * z]);
    let d = a.into_data();
    match d.try_to_vec::<i64>() {
        Ok(v) => v.into_iter().map(|i| i as u8).collect(),
        Err(_) => d
            .convert::<i64>()
            .try_to_vec::<i64>()
            .unwrap_or_default()
            .into_iter()
            .map(|i| i as u8)
            .collect(),
    }
}

/// Runs the network (no gradient) over the frames of one sequence in order, feeding the hidden
/// states through the warp; calls `each(frame_index, logits)` per frame.
pub fn run_sequence(
    net: &SlcfNet,
    cfg: &Config,
    frames: &[PreparedFrame],
    device: &Device,
    each: impl FnMut(usize, &Tensor<5>),
) {
    run_sequence_q(net, cfg, frames, device, None, each)
}

/// [`run_sequence`] with the int8 engine's quantization simulated when `q` is given
/// ([`SlcfNet::forward_q`]): the hidden state carried is then the quantized one, as the int8
/// engine carries it.
pub fn run_sequence_q(
    net: &SlcfNet,
    cfg: &Config,
    frames: &[PreparedFrame],
    device: &Device,
    q: Option<&FakeQuant>,
    mut each: impl FnMut(usize, &Tensor<5>),
) {
    let mut prev: Option<(Tensor<5>, Tensor<5>)> = None;
    for (i, f) in frames.iter().enumerate() {
        let maps = if i > 0 && prev.is_some() {
            Some(warp_maps(cfg, &frames[i - 1], f))
        } else {
            None
        };
        let ft = frame_tensors(
            cfg,
            f,
            &Augment::NONE,
            maps.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
            device,
        );
        let out = net.forward_q(cfg, &ft, prev.take(), q);
        each(i, &out.logits);
        prev = Some((out.h1, out.h2));
    }
}

/// QAT: re-calibrates the activation ranges for the current weights, so that the fake
/// quantization follows the weights as they move: exports `net` to `out/qat-ranges.f32.slcf`,
/// quantizes it as `slcf quantize` does (recommended estimator; nearest rounding and the first
/// [`QAT_CALIB_FRAMES`] frames of each training sequence, to keep it short) into
/// `out/model.int8.slcf`, and reads the ranges back.
fn refresh_ranges(o: &TrainOptions, cfg: &Config, net: &SlcfNet) -> Result<FakeQuant, TrainError> {
    let f32_path = o.out.join("qat-ranges.f32.slcf");
    let int8_path = o.out.join("model.int8.slcf");
    super::export::export(net, cfg, slcf_core::config::Precision::F32, &f32_path)?;
    let ds = super::prepare::open_dataset(&o.data)?;
    // A distilled student is the int8 file's source: calibrate it as `slcf quantize` would.
    let frames = (o.qat_teacher.is_none()).then_some(QAT_CALIB_FRAMES);
    crate::quantize::quantize_file(
        &f32_path,
        &ds,
        &o.train,
        frames,
        crate::quantize::Ranges::recommended(),
        crate::quantize::rounding::Rounding::Nearest,
        None,
        &int8_path,
        |_, _| {},
    )
    .map_err(|e| TrainError::Model {
        path: int8_path.clone(),
        why: format!("re-calibrating the QAT ranges failed: {e}"),
    })?;
    FakeQuant::from_int8_file(&int8_path, cfg)
}

/// Frames per training sequence that `refresh_ranges` calibrates on.
pub const QAT_CALIB_FRAMES: usize = 4;

/// The label agreement of the fake-quantized forward with the float forward's labels `float`
/// (per sequence, per frame, 1:1 grid: [`validate_labels`]'s) on the validation sequences;
/// the fake-quantized forward carries its own state over each sequence.
pub fn qat_agreement(
    net: &SlcfNet,
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    float: &[Vec<Vec<u8>>],
    device: &Device,
    fq: &FakeQuant,
) -> Agreement {
    let mut agree = Agreement::default();
    for (seq, float) in val.iter().zip(float) {
        run_sequence_q(net, cfg, seq, device, Some(fq), |i, logits| {
            if let (Some(f), Some(fr)) = (float.get(i), seq.get(i)) {
                agree.add(f, &to_full(cfg, &argmax_labels(logits)), &fr.fov_full);
            }
        });
    }
    agree
}

/// Upsamples L1 labels to 1:1 (nearest) for evaluation.
pub fn to_full(cfg: &Config, l1: &[u8]) -> Vec<u8> {
    let g = cfg.grid(0);
    let s = cfg.grid_scale(0);
    let mut out = vec![0u8; 256 * 256 * 32];
    for x in 0..256 {
        for y in 0..256 {
            for z in 0..32 {
                let src = ((x / s) * g.y + y / s) * g.z + z / s;
                out[(x * 256 + y) * 32 + z] = l1.get(src).copied().unwrap_or(0);
            }
        }
    }
    out
}

/// Evaluates `net` on the validation sequences (1:1, accumulated-GT) in the FoV and full grid.
pub fn validate(
    net: &SlcfNet,
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    device: &Device,
) -> (Scores, Scores) {
    validate_labels(net, cfg, val, device).0
}

/// [`validate`], also returning the predicted labels (per sequence, per frame, 1:1 grid) for
/// [`qat_agreement`].
pub fn validate_labels(
    net: &SlcfNet,
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    device: &Device,
) -> ((Scores, Scores), Vec<Vec<Vec<u8>>>) {
    let mut acc = EvalAcc::default();
    let mut labels = Vec::new();
    for seq in val {
        let mut preds = Vec::new();
        run_sequence(net, cfg, seq, device, |i, logits| {
            let pred = to_full(cfg, &argmax_labels(logits));
            acc.add(&pred, &seq[i].labels_full, &seq[i].fov_full);
            preds.push(pred);
        });
        labels.push(preds);
    }
    ((acc.fov.scores(), acc.full.scores()), labels)
}

/// The three trivial baselines on the validation frames: all-empty, the single scan's
/// occupancy (geometry only, occupied voxels labelled with the most frequent training class so
/// that the IoU is the occupancy's; its mIoU is that of the third baseline), and the same
/// occupancy labelled with the most frequent training class. A fourth line is a reference, not
/// a baseline: the L1 ground truth itself (unknown as empty) upsampled to 1:1 as the network's
/// output is, i.e. what a perfect L1 predictor scores against the 1:1 ground truth (the
/// resolution ceiling of `l1_scale`).
pub fn baselines(
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    top_class: u8,
) -> Vec<(String, Scores, Scores)> {
    let mut empty = EvalAcc::default();
    let mut occ = EvalAcc::default();
    let mut ceiling = EvalAcc::default();
    for f in val.iter().flatten() {
        let l1: Vec<u8> = f
            .labels_l1
            .iter()
            .map(|&l| if l == 255 { 0 } else { l })
            .collect();
        ceiling.add(&to_full(cfg, &l1), &f.labels_full, &f.fov_full);
        let zeros = vec![0u8; f.labels_full.len()];
        empty.add(&zeros, &f.labels_full, &f.fov_full);
        let p: Vec<u8> = f
            .scan_occ
            .iter()
            .map(|&o| if o != 0 { top_class } else { 0 })
            .collect();
        occ.add(&p, &f.labels_full, &f.fov_full);
    }
    vec![
        ("all-empty".into(), empty.fov.scores(), empty.full.scores()),
        (
            format!("single-scan occupancy labelled {top_class}"),
            occ.fov.scores(),
            occ.full.scores(),
        ),
        (
            format!("(ceiling) L1 ground truth upsampled x{}", cfg.grid_scale(0)),
            ceiling.fov.scores(),
            ceiling.full.scores(),
        ),
    ]
}

/// Post-hoc calibration of the empty/occupied decision: runs `net` over the training sequences
/// (no augmentation), and returns the offset `b` added to the empty logit (i.e. to `cls.b[0]`)
/// that maximizes the completion IoU over their known L1 voxels, searched on a grid of
/// -8..=8 in steps of 0.25. Only training frames are used (the validation sequence stays
/// held out). A voxel is predicted occupied when `max_{c>0} logit_c > logit_0 + b`.
pub fn calibrate_empty_bias(
    net: &SlcfNet,
    cfg: &Config,
    train: &[Vec<PreparedFrame>],
    device: &Device,
) -> f32 {
    let offsets: Vec<f32> = (-32..=32).map(|i| i as f32 * 0.25).collect();
    // (tp, fp, fn) per offset.
    let mut acc = vec![[0u64; 3]; offsets.len()];
    for seq in train {
        run_sequence(net, cfg, seq, device, |i, logits| {
            let [_, c, x, y, z] = logits.dims();
            let l = x * y * z;
            let v = tensor_vec(logits.to_data());
            for (vox, &gt) in seq[i].labels_l1.iter().enumerate().take(l) {
                if gt == 255 {
                    continue;
                }
                let e = v[vox];
                let best = (1..c)
                    .map(|k| v[k * l + vox])
                    .fold(f32::NEG_INFINITY, f32::max);
                let margin = best - e; // occupied iff margin > b
                for (o, a) in offsets.iter().zip(acc.iter_mut()) {
                    match (margin > *o, gt != 0) {
                        (true, true) => a[0] += 1,
                        (true, false) => a[1] += 1,
                        (false, true) => a[2] += 1,
                        _ => {}
                    }
                }
            }
        });
    }
    let iou = |a: &[u64; 3]| a[0] as f64 / (a[0] + a[1] + a[2]).max(1) as f64;
    let mut best = (0.0f32, -1.0f64);
    for (o, a) in offsets.iter().zip(&acc) {
        if iou(a) > best.1 {
            best = (*o, iou(a));
        }
    }
    best.0
}

fn write_log(path: &Path, v: &serde_json::Value) -> Result<(), TrainError> {
    let io = |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io)?;
    writeln!(f, "{v}").map_err(io)
}

fn save_ckpt(
    dir: &Path,
    net: &SlcfNet,
    optim: &ModuleOptimizer,
    st: &CkptState,
) -> Result<(), TrainError> {
    let bad = |why: String| TrainError::Checkpoint {
        path: dir.to_path_buf(),
        why,
    };
    let tmp = dir.with_extension("tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|source| TrainError::Io {
        path: tmp.clone(),
        source,
    })?;
    net.clone()
        .save_file(tmp.join("model.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    optim
        .save(tmp.join("optim.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    let js = serde_json::to_vec_pretty(st).map_err(|e| bad(e.to_string()))?;
    std::fs::write(tmp.join("state.json"), js).map_err(|source| TrainError::Io {
        path: tmp.join("state.json"),
        source,
    })?;
    let _ = std::fs::remove_dir_all(dir);
    std::fs::rename(&tmp, dir).map_err(|source| TrainError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

fn load_ckpt(
    dir: &Path,
    net: SlcfNet,
    optim: ModuleOptimizer,
) -> Result<(SlcfNet, ModuleOptimizer, CkptState), TrainError> {
    let bad = |why: String| TrainError::Checkpoint {
        path: dir.to_path_buf(),
        why,
    };
    let js = std::fs::read(dir.join("state.json")).map_err(|source| TrainError::Io {
        path: dir.join("state.json"),
        source,
    })?;
    let st: CkptState = serde_json::from_slice(&js).map_err(|e| bad(e.to_string()))?;
    let rec = ModuleRecord::load(dir.join("model.bpk")).map_err(|e| bad(e.to_string()))?;
    let net = net.try_load_record(rec).map_err(|e| bad(e.to_string()))?;
    let optim = optim
        .load(dir.join("optim.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    Ok((net, optim, st))
}

/// Trains a network with `o`; returns the loss history, validation records and timing, and
/// writes `out/log.jsonl`, `out/curve.png`, `out/ckpt/`, `out/model.f32.slcf` and
/// `out/model.f16.slcf`.
pub fn train(o: &TrainOptions) -> Result<TrainSummary, TrainError> {
    o.validate()?;
    super::fast::tune_allocator();
    let device = super::device(o.gpu)?;
    let ad = device.clone().autodiff();
    let cfg = o.config();
    std::fs::create_dir_all(&o.out).map_err(|source| TrainError::Io {
        path: o.out.clone(),
        source,
    })?;

    let mut fake = o
        .qat
        .as_deref()
        .map(|p| FakeQuant::from_int8_file(p, &cfg))
        .transpose()?;
    let teacher = match &o.qat_teacher {
        Some(path) => {
            let (t, file_cfg) = super::export::load_slcf(path, &device)?;
            let mut want = cfg;
            want.precision = file_cfg.precision;
            if file_cfg != want {
                return Err(TrainError::Model {
                    path: path.clone(),
                    why: "the teacher's configuration differs from the one being trained".into(),
                });
            }
            Some(t.with_ops(if o.gpu { OpSet::Burn } else { o.ops }))
        }
        None => None,
    };
    let Prepared {
        train: train_seqs,
        val: val_seqs,
    } = load_sequences(o, &cfg)?;
    let mut pairs = Vec::new();
    for (si, seq) in train_seqs.iter().enumerate() {
        for i in 1..seq.len() {
            if seq[i].frame == seq[i - 1].frame + 1 {
                pairs.push((si, i));
            }
        }
    }
    if pairs.is_empty() {
        return Err(TrainError::NoPairs {
            seqs: o.train.join(","),
        });
    }
    let mut counts = vec![0u64; cfg.classes as usize];
    for f in train_seqs.iter().flatten() {
        for &y in &f.labels_l1 {
            if let Some(c) = counts.get_mut(y as usize) {
                *c += 1;
            }
        }
    }
    let top_class = (1..counts.len()).max_by_key(|&c| counts[c]).unwrap_or(1) as u8;
    let mut class_weight = class_weights(&counts, o.class_weight_power);
    if let Some(w) = class_weight.first_mut() {
        *w *= o.empty_weight;
    }
    let total: u64 = counts.iter().sum::<u64>().max(1);
    let prior: Vec<f32> = counts
        .iter()
        .map(|&n| ((n.max(1) as f64) / total as f64).ln() as f32)
        .collect();

    let mut net = SlcfNet::new_seeded(&cfg, &ad, o.seed).with_cls_bias(&prior, &ad);
    if o.aux2d > 0.0 {
        net = net.with_aux(&cfg, &ad, o.seed);
    }
    let mut optim = AdamWConfig::new()
        .with_weight_decay(o.weight_decay as f32)
        .with_epsilon(1e-8)
        .init();
    let ckpt = o.out.join("ckpt");
    let log = o.out.join("log.jsonl");
    let mut st = CkptState {
        step: 0,
        seed: o.seed,
        config: cfg,
        class_weight: class_weight.clone(),
        losses: vec![],
        val: vec![],
        step_calibrated: None,
    };
    if o.resume && ckpt.join("state.json").exists() {
        let (n, op, s) = load_ckpt(&ckpt, net, optim)?;
        if s.config != cfg {
            return Err(TrainError::Checkpoint {
                path: ckpt,
                why: "it was trained with another configuration".into(),
            });
        }
        net = n;
        optim = op;
        st = s;
    } else {
        let _ = std::fs::remove_file(&log);
        if let Some(path) = &o.init_from {
            let (n, file_cfg) = super::export::load_slcf(path, &ad)?;
            let mut want = cfg;
            want.precision = file_cfg.precision;
            if file_cfg != want {
                return Err(TrainError::Model {
                    path: path.clone(),
                    why: "its configuration differs from the one being trained (--sigma, --init)"
                        .into(),
                });
            }
            net = if o.aux2d > 0.0 {
                n.with_aux(&cfg, &ad, o.seed)
            } else {
                n
            };
            st.step = o.start_step;
            write_log(
                &log,
                &serde_json::json!({"init_from": path, "start_step": o.start_step}),
            )?;
        }
    }
    let class_weight = st.class_weight.clone();
    // The fast ops are CPU kernels: the GPU backend runs burn's own.
    let ops = if o.gpu { OpSet::Burn } else { o.ops };
    let mut net = net.with_ops(ops);

    let base = baselines(&cfg, &val_seqs, top_class);
    for (name, fov, full) in &base {
        write_log(
            &log,
            &serde_json::json!({"baseline": name, "fov": fov, "full": full}),
        )?;
    }
    let gflop_per_step = 2.0 * 3.0 * 2.0 * cfg.frame_macs() as f64 / 1e9;
    let bar = if o.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(o.steps)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(st.step);
    let started = Instant::now();
    let first_step = st.step;
    // Distillation: the teacher's float labels on the validation frames never change.
    let teacher_labels = match &teacher {
        Some(t) if !val_seqs.is_empty() => {
            let ((fov, full), labels) = validate_labels(t, &cfg, &val_seqs, &device);
            bar.println(format!(
                "teacher: val FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2}",
                100.0 * fov.iou,
                100.0 * fov.miou,
                100.0 * full.iou,
                100.0 * full.miou
            ));
            Some(labels)
        }
        _ => None,
    };
    let do_val = |net: &SlcfNet,
                  st: &mut CkptState,
                  optim: &ModuleOptimizer,
                  fake: Option<&FakeQuant>|
     -> Result<(), TrainError> {
        if let (Some(labels), Some(fq)) = (&teacher_labels, fake) {
            // Distillation: the student's own float labels do not matter, only how its int8
            // simulation agrees with the teacher.
            let p = qat_agreement(&net.valid(), &cfg, &val_seqs, labels, &device, fq).percent();
            bar.println(format!(
                "step {}: fake-quant student vs teacher agreement: all {:.2} % FoV {:.2} % \
                     occupied FoV {:.2} %",
                st.step, p[0], p[1], p[2]
            ));
            write_log(
                &log,
                &serde_json::json!({"step": st.step, "val_qat_agreement": {"all": p[0], "fov": p[1], "occupied_fov": p[2]}, "teacher": true}),
            )?;
        } else if !val_seqs.is_empty() {
            let plain = net.valid();
            let ((fov, full), float) = validate_labels(&plain, &cfg, &val_seqs, &device);
            bar.println(format!(
                "step {}: val FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2}",
                st.step,
                100.0 * fov.iou,
                100.0 * fov.miou,
                100.0 * full.iou,
                100.0 * full.miou
            ));
            write_log(
                &log,
                &serde_json::json!({"step": st.step, "val_fov": fov, "val_full": full}),
            )?;
            if let Some(fq) = fake {
                let p = qat_agreement(&plain, &cfg, &val_seqs, &float, &device, fq).percent();
                bar.println(format!(
                    "step {}: fake-quant vs float agreement: all {:.2} % FoV {:.2} % \
                         occupied FoV {:.2} %",
                    st.step, p[0], p[1], p[2]
                ));
                write_log(
                    &log,
                    &serde_json::json!({"step": st.step, "val_qat_agreement": {"all": p[0], "fov": p[1], "occupied_fov": p[2]}}),
                )?;
            }
            st.val.push(ValRecord {
                step: st.step,
                fov,
                full,
            });
        }
        save_ckpt(&ckpt, net, optim, st)?;
        super::export::export(
            &net.valid(),
            &cfg,
            slcf_core::config::Precision::F32,
            &o.out.join("model.f32.slcf"),
        )?;
        let v: Vec<(u64, f64, f64)> = st
            .val
            .iter()
            .map(|r| (r.step, r.fov.iou, r.fov.miou))
            .collect();
        super::plot::draw(&o.out.join("curve.png"), &st.losses, &v)
    };
    // QAT: the ranges follow the weights before each validation that reports the agreement.
    let refresh = |fake: Option<FakeQuant>, net: &SlcfNet| match fake {
        Some(_) if !val_seqs.is_empty() => refresh_ranges(o, &cfg, &net.valid()).map(Some),
        f => Ok(f),
    };
    while st.step < o.steps {
        let t0 = Instant::now();
        let step = st.step;
        let (si, i) = pairs[pair_at(o.seed, step, pairs.len())];
        let mut rng = step_rng(o.seed, step);
        let aug = if o.flip || o.jitter > 0.0 {
            let mut a = Augment::random(&mut rng, o.jitter);
            a.flip &= o.flip;
            a
        } else {
            Augment::NONE
        };
        let seq = &train_seqs[si];
        let (fa, fb) = (&seq[i - 1], &seq[i]);
        let mut aux_value = None;
        let (burned, loss, qat_loss) = if let (Some(teacher), Some(fq)) = (&teacher, &fake) {
            let k = burn_in_len((o.burn_in, o.burn_in_init), &mut rng, seq, i - 1);
            let kl = distill_kl(
                (teacher, &net, fq, o.qat_occupied_weight),
                &cfg,
                seq,
                i,
                k,
                &aug,
                (&device, &ad),
            );
            let v = tensor_vec(kl.clone().into_data())
                .first()
                .map(|&v| v as f64);
            (k, kl.mul_scalar(o.qat_weight), v)
        } else {
            let (burned, start) = burn_in_state(
                (o.burn_in, o.burn_in_init),
                &mut rng,
                &net,
                &cfg,
                seq,
                i - 1,
                &aug,
                &ad,
            );
            let PairLoss {
                loss,
                ta,
                tb,
                oa,
                ob,
                la,
                lb,
                w1,
                start,
            } = pair_loss(&net, &cfg, (fa, fb), &aug, start, &class_weight, &ad);
            let mut loss = loss;
            if o.aux2d > 0.0 {
                let a = aux_loss(&cfg, &oa, fa, aug.flip, &class_weight, &ad);
                let b = aux_loss(&cfg, &ob, fb, aug.flip, &class_weight, &ad);
                if let (Some(a), Some(b)) = (a, b) {
                    let l = (a + b).div_scalar(2.0);
                    aux_value = tensor_vec(l.clone().into_data()).first().map(|&v| v as f64);
                    loss = loss + l.mul_scalar(o.aux2d);
                }
            }
            let mut qat_loss = None;
            if let Some(fq) = &fake {
                let qa = net.forward_q(&cfg, &ta, start, Some(fq));
                let qb = net.forward_q(&cfg, &tb, Some((qa.h1.clone(), qa.h2.clone())), Some(fq));
                let kl = (agreement_kl(la.clone(), logits2(&qa.logits))
                    + agreement_kl(lb.clone(), logits2(&qb.logits)))
                .div_scalar(2.0);
                qat_loss = tensor_vec(kl.clone().into_data())
                    .first()
                    .map(|&v| v as f64);
                loss = loss + kl.mul_scalar(o.qat_weight);
            }
            if o.consistency > 0.0 {
                let prev = argmax_labels(&oa.logits.clone().detach());
                let l = w1.len();
                let pseudo: Vec<i64> = w1
                    .iter()
                    .map(|&j| {
                        if j == u32::MAX {
                            0
                        } else {
                            prev[j as usize] as i64
                        }
                    })
                    .collect();
                let overlap: Vec<f32> = w1
                    .iter()
                    .map(|&j| if j == u32::MAX { 0.0 } else { 1.0 })
                    .collect();
                let pseudo = Tensor::<2, Int>::from_data(TensorData::new(pseudo, [1, l]), &ad);
                let overlap = Tensor::<2>::from_data(TensorData::new(overlap, [1, l]), &ad);
                loss = loss + consistency(lb, pseudo, overlap).mul_scalar(o.consistency);
            }
            (burned, loss, qat_loss)
        };
        let value = tensor_vec(loss.clone().into_data())
            .first()
            .copied()
            .unwrap_or(f32::NAN) as f64;
        if value.is_finite() {
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(lr_at(o, step), net, grads);
        } else {
            // A non-finite loss would poison the weights and the optimizer state: skip the
            // update (it is in the log as a non-finite loss).
            bar.println(format!(
                "step {}: non-finite loss, update skipped",
                step + 1
            ));
        }
        st.step += 1;
        st.losses.push((st.step, value));
        let dt = t0.elapsed().as_secs_f64();
        write_log(
            &log,
            &serde_json::json!({"step": st.step, "loss": value, "lr": lr_at(o, step), "secs": dt, "pair": [fb.seq, fb.frame], "burn_in": burned, "qat_kl": qat_loss, "aux2d": aux_value}),
        )?;
        bar.set_position(st.step);
        bar.set_message(format!(
            "loss {value:.4} | {dt:.2} s/step | {:.1} GFLOP/s",
            gflop_per_step / dt
        ));
        if o.val_every > 0 && st.step.is_multiple_of(o.val_every) && st.step < o.steps {
            fake = refresh(fake, &net)?;
            do_val(&net, &mut st, &optim, fake.as_ref())?;
        }
        if o.max_secs
            .is_some_and(|m| started.elapsed().as_secs_f64() >= m)
        {
            bar.println(format!("time budget reached after step {}", st.step));
            break;
        }
    }
    fake = refresh(fake, &net)?;
    do_val(&net, &mut st, &optim, fake.as_ref())?;
    if o.calibrate_empty {
        let b = calibrate_empty_bias(&net.valid(), &cfg, &train_seqs, &device);
        let mut bias = tensor_vec(net.cls.bias.val().into_data());
        if let Some(b0) = bias.first_mut() {
            *b0 += b;
        }
        net = net.with_cls_bias(&bias, &ad);
        bar.println(format!(
            "calibrated the empty-class bias by {b:+.2} on the training frames"
        ));
        write_log(
            &log,
            &serde_json::json!({"step": st.step, "calibrate_empty": b}),
        )?;
        st.step_calibrated = Some(b);
        do_val(&net, &mut st, &optim, fake.as_ref())?;
    }
    bar.finish();
    let done = st.step - first_step;
    let secs_per_step = if done > 0 {
        started.elapsed().as_secs_f64() / done as f64
    } else {
        0.0
    };
    let plain = net.valid();
    let model = o.out.join("model.f32.slcf");
    super::export::export(&plain, &cfg, slcf_core::config::Precision::F32, &model)?;
    super::export::export(
        &plain,
        &cfg,
        slcf_core::config::Precision::F16,
        &o.out.join("model.f16.slcf"),
    )?;
    let summary = TrainSummary {
        losses: st.losses.clone(),
        val: st.val.clone(),
        baselines: base,
        steps_run: done,
        secs_per_step,
        gflop_per_step,
        model,
    };
    let js = serde_json::to_vec_pretty(&summary).map_err(|e| TrainError::Checkpoint {
        path: o.out.clone(),
        why: e.to_string(),
    })?;
    std::fs::write(o.out.join("summary.json"), js).map_err(|source| TrainError::Io {
        path: o.out.join("summary.json"),
        source,
    })?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distill_weights_follow_the_fov_share_and_the_teachers_occupancy() {
        let cfg = SLCF_S;
        let g = cfg.grid(0);
        let full = |x: usize, y: usize, z: usize| (x * 256 + y) * 32 + z;
        let mut fov = vec![0u8; 256 * 256 * 32];
        // L1 voxel 0 = (0, 0, 0): 4 of its 8 children in the FoV; voxel 1 = (0, 0, 1): all 8;
        // the teacher calls voxels 1 and 2 occupied, the student voxel 3.
        for (dx, dy, dz) in [(0, 0, 0), (1, 0, 0), (0, 1, 1), (1, 1, 1)] {
            fov[full(dx, dy, dz)] = 1;
        }
        for d in 0..8 {
            fov[full(d & 1, (d >> 1) & 1, 2 + (d >> 2))] = 1;
        }
        let mut teacher = vec![0u8; g.len()];
        teacher[1] = 9;
        teacher[2] = 15;
        let mut student = vec![0u8; g.len()];
        student[3] = 11;
        let w = distill_weights(&cfg, &fov, &teacher, &student, 4.0);
        assert_eq!(w.len(), g.len());
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(w[0], 0.6), "{}", w[0]);
        assert!(close(w[1], 1.1 * 5.0), "{}", w[1]);
        assert!(close(w[2], 0.1 * 5.0), "{}", w[2]);
        assert!(close(w[3], 0.1 * 5.0), "{}", w[3]);
        assert!(w[4..].iter().all(|&v| close(v, 0.1)));
    }
}
