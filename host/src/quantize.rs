//! Post-training static quantization of a float `.slcf` model to int8 (docs/conventions.md "Numerics").
//!
//! 1. **Calibration**: the core's f32 engine runs the calibration frames *in sequence order*
//!    (hidden state carried, so h1/h2 are calibrated as they are used); a [`Probe`] records,
//!    per activation tensor, min, max and a strided sample of values.
//! 2. **Ranges**: [`Estimator::MinMax`] or [`Estimator::Percentile`] (two-sided, on the
//!    sample); every range is widened to contain 0 so that real zero is exact (padding, ReLU,
//!    "outside" in the warp). Shared-scale groups of `docs/contracts.md`: the three laterals
//!    (`ActId::Lat`, one probe entry each) and the add outputs with h1/h2 (the engine reports
//!    both under `ActId::H1`/`ActId::H2`) are collected into one entry each.
//! 3. **Parameters**: activations asymmetric per tensor (`scale = (hi - lo) / 255`,
//!    `zp = round(-128 - lo / scale)`), weights symmetric per output channel
//!    (`s_w = max|w| / 127`), bias `round(b / (s_in s_w))` in i32, requantization multipliers
//!    `s_in s_w / s_out` as Q31 + shift, the two adds as TFLite Add, the GDP multiplier and
//!    Gaussian table; the image input is fixed at scale 1/128, zero point 0.
//!
//! Everything float happens here, on the host; the int8 file carries only integers for the
//! target's arithmetic (scales stay in the header for host-side dequantization).

use std::collections::BTreeMap;
use std::path::Path;

use slcf_core::config::{Config, LayerId, Precision, LAYERS};
use slcf_core::gdp::{self, lut as gdp_lut};
use slcf_core::graph::{ActView, Engine, EngineError, Probe};
use slcf_core::kernels::requant::{quantize_multiplier, AddQuant};
use slcf_core::model::quant::{ActId, ActQuant, AddParams, GdpParams, QuantParams, ACTS};
use slcf_core::model::tensor::TensorId;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;

pub mod equalize;
pub mod rounding;

pub use rounding::Rounding;

use crate::frames::{FrameError, SequenceInputs};
use crate::kitti::{Dataset, KittiError};
use crate::model_io::{AlignedModelBytes, LoadedModel, ModelIoError, ModelWriter, TensorData};

/// How an activation's range is estimated from the calibration values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Estimator {
    /// The observed minimum and maximum.
    MinMax,
    /// The given two-sided percentile (e.g. 99.99: the 0.01 % and 99.99 % quantiles).
    Percentile(f64),
    /// The clipping range `alpha * [min, max]` (alpha in 0.01..=1 by 0.01) whose int8
    /// quantize-dequantize has the smallest mean squared error on the calibration sample:
    /// trades clipping of the rare tail against rounding of the bulk (a numerical search in
    /// the spirit of Banner et al. 2019, ACIQ, without fitting a distribution).
    Mse,
}

/// The range estimator of every activation: a default and per-activation overrides.
#[derive(Clone, Debug, PartialEq)]
pub struct Ranges {
    /// Estimator of every activation without an override.
    pub default: Estimator,
    /// `(activation, estimator)` pairs that replace the default.
    pub overrides: Vec<(ActId, Estimator)>,
}

impl Ranges {
    /// What `slcf quantize` uses unless told otherwise: [`Estimator::Mse`] everywhere, except the
    /// recurrent state h1 (with the `add1` output, one quantization) at percentile 99.95.
    /// Measured on kitti-mini sequence 09 with the shipped SLCF-S (models/README.md): MSE
    /// clipping lifts the L3 SQNR by 5-6 dB over percentile 99.99; on h1 the MSE range, like
    /// min-max, is too wide, and a tighter percentile (99.5) makes the int8 state drift from frame
    /// to frame, while 99.95 keeps agreement flat over the sequence.
    pub fn recommended() -> Self {
        Ranges {
            default: Estimator::Mse,
            overrides: vec![(ActId::H1, Estimator::Percentile(99.95))],
        }
    }

    /// The estimator of activation `id`.
    pub fn of(&self, id: ActId) -> Estimator {
        self.overrides
            .iter()
            .rev()
            .find(|(a, _)| *a == id)
            .map_or(self.default, |(_, e)| *e)
    }
}

impl From<Estimator> for Ranges {
    fn from(default: Estimator) -> Self {
        Ranges {
            default,
            overrides: Vec::new(),
        }
    }
}

/// Errors of quantization.
#[derive(Debug, thiserror::Error)]
pub enum QuantizeError {
    /// Cross-layer equalization failed.
    #[error(transparent)]
    Equalize(#[from] equalize::EqualizeError),
    /// Reading or writing a model file.
    #[error(transparent)]
    Model(#[from] ModelIoError),
    /// Reading the dataset.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// Preparing a frame.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The input model is not a float (f32) model.
    #[error("{path}: is a {found:?} model; quantize needs an f32 model")]
    NotFloat {
        /// The model file.
        path: String,
        /// Its precision.
        found: Precision,
    },
    /// The engine failed on a calibration frame.
    #[error("calibration sequence {seq} frame {frame}: {err:?}")]
    Engine {
        /// Sequence.
        seq: String,
        /// Frame.
        frame: u32,
        /// Engine error.
        err: EngineError,
    },
    /// No calibration frame was run.
    #[error("no calibration frames (sequences {0:?})")]
    NoFrames(Vec<String>),
    /// An activation never reported a value (a bug in the probe wiring).
    #[error("activation `{0}` was never observed during calibration")]
    Unobserved(&'static str),
    /// A derived parameter is out of range (e.g. a multiplier >= 2^31).
    #[error("quantizing {what}: {detail}")]
    Param {
        /// Which tensor or parameter.
        what: String,
        /// Why.
        detail: String,
    },
}

/// Calibration statistics of one activation tensor.
#[derive(Clone, Debug, Default)]
pub struct ActStats {
    /// Smallest value seen.
    pub min: f32,
    /// Largest value seen.
    pub max: f32,
    /// Values seen.
    pub count: u64,
    /// A strided sample of the values (for percentiles).
    pub sample: Vec<f32>,
}

/// Collects [`ActStats`] from the f32 engine.
#[derive(Default)]
pub struct Collector {
    /// Statistics per activation.
    pub stats: BTreeMap<u8, ActStats>,
    /// Keep one value in `stride` per tensor (bounded memory).
    pub stride: usize,
    /// Input-patch moments for [`Rounding::Optimized`] (collected when present).
    pub moments: Option<rounding::Moments>,
    /// Calibration frames run (set by [`calibrate_with`]).
    pub frames: usize,
}

impl Probe for Collector {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        let ActView::F32(v) = view else { return };
        let stride = self.stride.max(1);
        let s = self.stats.entry(id as u8).or_insert_with(|| ActStats {
            min: f32::INFINITY,
            max: f32::NEG_INFINITY,
            ..Default::default()
        });
        for &x in v {
            if x < s.min {
                s.min = x;
            }
            if x > s.max {
                s.max = x;
            }
        }
        s.count += v.len() as u64;
        s.sample.extend(v.iter().step_by(stride).copied());
        if let Some(m) = self.moments.as_mut() {
            m.observe(id, v);
        }
    }
}

/// Real range `[lo, hi]` (containing 0) of an activation under an estimator.
pub fn act_range(s: &ActStats, est: Estimator) -> (f32, f32) {
    let (lo, hi) = match est {
        Estimator::MinMax => (s.min, s.max),
        Estimator::Percentile(p) => {
            let mut v = s.sample.clone();
            v.sort_by(f32::total_cmp);
            if v.is_empty() {
                (s.min, s.max)
            } else {
                let q = |f: f64| v[((f * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
                let tail = (100.0 - p.clamp(50.0, 100.0)) / 100.0;
                // A bound that is exactly 0 (ReLU) stays 0.
                let lo = if s.min >= 0.0 { 0.0 } else { q(tail) };
                (lo, q(1.0 - tail))
            }
        }
        Estimator::Mse => mse_range(s),
    };
    (lo.min(0.0), hi.max(0.0))
}

/// Values of the calibration sample used by the MSE search (a strided subset above this).
const MSE_SAMPLE: usize = 262_144;

/// [`Estimator::Mse`]: the `alpha * [min, max]` range of least quantization MSE on the sample.
fn mse_range(s: &ActStats) -> (f32, f32) {
    let (lo0, hi0) = (s.min.min(0.0), s.max.max(0.0));
    if s.sample.is_empty() || !(hi0 - lo0).is_finite() || hi0 - lo0 <= 0.0 {
        return (lo0, hi0);
    }
    let step = s.sample.len().div_ceil(MSE_SAMPLE).max(1);
    let sample: Vec<f32> = s.sample.iter().step_by(step).copied().collect();
    let mut best = (lo0, hi0, f64::INFINITY);
    for k in 1..=100u32 {
        let a = k as f32 / 100.0;
        let (lo, hi) = (a * lo0, a * hi0);
        let q = act_quant(lo, hi);
        let (scale, zp) = (q.scale, q.zero_point as f32);
        let err: f64 = sample
            .iter()
            .map(|&x| {
                let xq = ((x / scale).round() + zp).clamp(-128.0, 127.0);
                let d = f64::from((xq - zp) * scale - x);
                d * d
            })
            .sum();
        if err < best.2 {
            best = (lo, hi, err);
        }
    }
    (best.0, best.1)
}

/// Asymmetric per-tensor int8 parameters for a real range containing 0.
pub fn act_quant(lo: f32, hi: f32) -> ActQuant {
    let span = (hi - lo).max(1e-8);
    let scale = span / 255.0;
    let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
    ActQuant {
        scale,
        zero_point: zp,
    }
}

/// Runs calibration: every frame of each sequence in `seqs` (up to `frames` per sequence, in
/// order, hidden state carried) through the f32 engine of `model`.
pub fn calibrate(
    model: &ModelFile<'_>,
    data: &Dataset,
    seqs: &[String],
    frames: Option<usize>,
    progress: impl FnMut(&str, u32),
) -> Result<Collector, QuantizeError> {
    calibrate_with(model, data, seqs, frames, Rounding::Nearest, progress)
}

/// [`calibrate`] that also collects what `rounding` needs: the input-patch moments of every
/// single-input conv for [`Rounding::Optimized`] (see [`rounding`]; about as long again as the
/// activation statistics).
pub fn calibrate_with(
    model: &ModelFile<'_>,
    data: &Dataset,
    seqs: &[String],
    frames: Option<usize>,
    rounding: Rounding,
    progress: impl FnMut(&str, u32),
) -> Result<Collector, QuantizeError> {
    let cfg = *model.config();
    let mut col = Collector {
        stride: 97,
        moments: (rounding == Rounding::Optimized).then(|| rounding::Moments::new(&cfg)),
        ..Default::default()
    };
    col.frames = run_calibration(model, data, seqs, frames, &mut col, progress)?;
    if let Some(m) = col.moments.as_mut() {
        m.finish();
    }
    Ok(col)
}

/// Runs every calibration frame (up to `frames` per sequence of `seqs`, in order, hidden state
/// carried) through the f32 engine of `model`, reporting the activations to `probe`; returns
/// the number of frames run.
pub fn run_calibration(
    model: &ModelFile<'_>,
    data: &Dataset,
    seqs: &[String],
    frames: Option<usize>,
    probe: &mut dyn Probe,
    mut progress: impl FnMut(&str, u32),
) -> Result<usize, QuantizeError> {
    let cfg = *model.config();
    let mut arena = vec![0u8; arena_len(&cfg)];
    let mut ran = 0usize;
    for name in seqs {
        let seq = SequenceInputs::open(data, name)?;
        let mut eng =
            Engine::new(model, &mut arena, &seq.camera).map_err(|err| QuantizeError::Engine {
                seq: name.clone(),
                frame: 0,
                err,
            })?;
        let take = frames.unwrap_or(usize::MAX);
        for (i, &f) in seq.frames.iter().take(take).enumerate() {
            let fd = seq.load(&cfg, f)?;
            eng.step_probed(&fd.inputs(i == 0), probe)
                .map_err(|err| QuantizeError::Engine {
                    seq: name.clone(),
                    frame: f,
                    err,
                })?;
            progress(name, f);
            ran += 1;
        }
    }
    if ran == 0 {
        return Err(QuantizeError::NoFrames(seqs.to_vec()));
    }
    Ok(ran)
}

/// The layer whose output channels the activation `id` holds (for `Lat`, the three laterals
/// share one layout: `lat1`; for `Gdp`, the laterals it sums): whose per-channel equalization
/// factors (`L.eq`) apply to it. `None` for the image and the logits (never equalized).
pub fn producer(id: ActId) -> Option<LayerId> {
    match id {
        ActId::Gdp => Some(LayerId::Lat1),
        ActId::Img | ActId::Logits => None,
        _ => LAYERS.iter().copied().find(|&l| layer_acts(l).1 == id),
    }
}

/// The activation feeding and the activation produced by each layer (int8 scales).
pub const fn layer_acts(l: LayerId) -> (ActId, ActId) {
    match l {
        LayerId::C0 => (ActId::Img, ActId::C0),
        LayerId::C1 => (ActId::C0, ActId::C1),
        LayerId::C2 => (ActId::C1, ActId::C2),
        LayerId::C3 => (ActId::C2, ActId::C3),
        LayerId::Lat1 => (ActId::C1, ActId::Lat),
        LayerId::Lat2 => (ActId::C2, ActId::Lat),
        LayerId::Lat3 => (ActId::C3, ActId::Lat),
        LayerId::E1 => (ActId::Gdp, ActId::E1),
        LayerId::D1 => (ActId::E1, ActId::D1),
        LayerId::E2 => (ActId::D1, ActId::E2),
        LayerId::D2 => (ActId::E2, ActId::D2),
        LayerId::E3 => (ActId::D2, ActId::E3),
        LayerId::U3 => (ActId::E3, ActId::U3),
        LayerId::F2 => (ActId::H2, ActId::H2),
        LayerId::U2 => (ActId::H2, ActId::U2),
        LayerId::F1 => (ActId::H1, ActId::H1),
        LayerId::Hd => (ActId::H1, ActId::Hd),
        LayerId::Cls => (ActId::Hd, ActId::Logits),
    }
}

fn param_err(what: impl Into<String>, detail: impl std::fmt::Debug) -> QuantizeError {
    QuantizeError::Param {
        what: what.into(),
        detail: format!("{detail:?}"),
    }
}

/// Builds the int8 model file from a float model and calibration statistics.
pub fn quantize_model(
    model: &ModelFile<'_>,
    col: &Collector,
    ranges: impl Into<Ranges>,
) -> Result<Vec<u8>, QuantizeError> {
    let ranges = ranges.into();
    quantize_model_with(model, col, |id, s| act_range(s, ranges.of(id)))
}

/// [`quantize_model`] with the range of each activation chosen by `range(id, stats)` (real
/// `[lo, hi]`, widened here to contain 0), for studies beyond [`Ranges`].
pub fn quantize_model_with(
    model: &ModelFile<'_>,
    col: &Collector,
    range: impl Fn(ActId, &ActStats) -> (f32, f32),
) -> Result<Vec<u8>, QuantizeError> {
    quantize_equalized(model, col, range, &[])
}

/// [`quantize_model_with`] for a model equalized by `gains` (recorded as the optional `L.eq`
/// tensors, so that the host can compare its activations with the unequalized float model's).
pub fn quantize_equalized(
    model: &ModelFile<'_>,
    col: &Collector,
    range: impl Fn(ActId, &ActStats) -> (f32, f32),
    gains: &[equalize::GroupGains],
) -> Result<Vec<u8>, QuantizeError> {
    let fcfg = *model.config();
    let mut act = [ActQuant::IMAGE; ACTS.len()];
    for id in ACTS {
        if id == ActId::Img || id == ActId::Logits {
            continue;
        }
        let s = col
            .stats
            .get(&(id as u8))
            .ok_or(QuantizeError::Unobserved(id.name()))?;
        let (lo, hi) = range(id, s);
        act[id.index()] = act_quant(lo.min(0.0), hi.max(0.0));
    }
    let cfg = Config {
        precision: Precision::Int8,
        ..fcfg
    };
    // The class logits are never stored: the int8 argmax compares `acc * mult` keys, for which
    // any output scale works. Pick the largest per-channel `s_in * s_w` so multipliers are <= 1.
    {
        let spec = cfg.conv(LayerId::Cls);
        let w = model.weights_f32(LayerId::Cls);
        let per = spec.weights_per_out();
        let max_w = w.chunks(per.max(1)).fold(0f32, |m, c| {
            m.max(c.iter().fold(0f32, |a, &x| a.max(x.abs())))
        });
        let s_w = if max_w > 0.0 { max_w / 127.0 } else { 1.0 };
        act[ActId::Logits.index()] = ActQuant {
            scale: act[ActId::Hd.index()].scale * s_w,
            zero_point: 0,
        };
    }

    // Adds: a = fused tensor (E2 / E1 before the add), b = the upsampled branch, out = H group.
    let add = |a: ActId, b: ActId, o: ActId| -> Result<AddParams, QuantizeError> {
        let (qa, qb, qo) = (act[a.index()], act[b.index()], act[o.index()]);
        let p = AddQuant::from_scales(
            f64::from(qa.scale),
            qa.zero_point,
            f64::from(qb.scale),
            qb.zero_point,
            f64::from(qo.scale),
            qo.zero_point,
        )
        .map_err(|e| param_err(format!("add into {}", o.name()), e))?;
        Ok(AddParams {
            left_shift: slcf_core::kernels::requant::ADD_LEFT_SHIFT,
            a_mult: p.mult_a,
            a_shift: p.shift_a,
            b_mult: p.mult_b,
            b_shift: p.shift_b,
            out_mult: p.mult_out,
            out_shift: p.shift_out,
        })
    };
    let add2 = add(ActId::E2, ActId::U3, ActId::H2)?;
    let add1 = add(ActId::E1, ActId::U2, ActId::H1)?;
    let (gm, gs) =
        gdp::multiplier_for(act[ActId::Lat.index()].scale, act[ActId::Gdp.index()].scale)
            .map_err(|e| param_err("gdp multiplier", e))?;
    let gdp_params = GdpParams {
        lut_shift: gdp_lut::LUT_SHIFT as u8,
        no_prior_q15: (f64::from(cfg.no_prior_weight) * f64::from(gdp_lut::Q15_ONE)).round() as u16,
        mult: gm,
        shift: gs,
    };
    let quant = QuantParams {
        act,
        add2,
        add1,
        gdp: gdp_params,
    };

    // Per layer tensors.
    struct LayerQ {
        w: Vec<i8>,
        b: Vec<i32>,
        m: Vec<i32>,
        s: Vec<i32>,
    }
    let mut layers: Vec<(LayerId, LayerQ)> = Vec::new();
    for l in LAYERS {
        let spec = cfg.conv(l);
        let w = model.weights_f32(l);
        let b = model.bias_f32(l);
        let per = spec.weights_per_out();
        let (a_in, a_out) = layer_acts(l);
        let s_in = f64::from(act[a_in.index()].scale);
        let s_out = f64::from(act[a_out.index()].scale);
        let mut lq = LayerQ {
            w: Vec::new(),
            b: Vec::new(),
            m: Vec::new(),
            s: Vec::new(),
        };
        for c in 0..spec.cout {
            let wc = &w[c * per..(c + 1) * per];
            let maxabs = wc.iter().fold(0f32, |m, &x| m.max(x.abs()));
            let s_w = if maxabs > 0.0 {
                f64::from(maxabs) / 127.0
            } else {
                1.0
            };
            match col.moments.as_ref().and_then(|m| m.of(l)) {
                Some(lm) => lq.w.extend(rounding::optimize_channel(wc, s_w, &lm.c)),
                None => lq.w.extend(
                    wc.iter()
                        .map(|&x| (f64::from(x) / s_w).round().clamp(-127.0, 127.0) as i8),
                ),
            }
            let bq = (f64::from(b[c]) / (s_in * s_w)).round();
            lq.b.push(bq.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32);
            let (m, s) = quantize_multiplier(s_in * s_w / s_out)
                .map_err(|e| param_err(format!("{} channel {c}", l.name()), e))?;
            lq.m.push(m);
            lq.s.push(s);
        }
        layers.push((l, lq));
    }
    // Initial states, at the h1 / h2 scales.
    let init_q = |level: usize, id: ActId| -> Vec<i8> {
        let q = act[id.index()];
        model
            .init_f32(level)
            .iter()
            .map(|&x| ((x / q.scale).round() + q.zero_point as f32).clamp(-128.0, 127.0) as i8)
            .collect()
    };
    let h1 = init_q(0, ActId::H1);
    let h2 = init_q(1, ActId::H2);
    let mut lut = vec![0u16; gdp_lut::lut_len(cfg.sigma_m).map_err(|e| param_err("gdp lut", e))?];
    gdp_lut::build_lut(cfg.sigma_m, cfg.no_prior_weight, &mut lut)
        .map_err(|e| param_err("gdp lut", e))?;

    let mut w = ModelWriter::new(cfg, Some(quant));
    for (l, lq) in &layers {
        w.add(TensorId::Weight(*l), TensorData::I8(&lq.w));
        w.add(TensorId::Bias(*l), TensorData::I32(&lq.b));
        w.add(TensorId::Mult(*l), TensorData::I32(&lq.m));
        w.add(TensorId::Shift(*l), TensorData::I32(&lq.s));
    }
    w.add(TensorId::H1Init, TensorData::I8(&h1));
    w.add(TensorId::H2Init, TensorData::I8(&h2));
    w.add(TensorId::GdpLut, TensorData::U16(&lut));
    let factors = equalize::layer_factors(gains);
    for (l, f) in &factors {
        w.add(TensorId::Equalization(*l), TensorData::F32(f));
    }
    w.finish().map_err(|e| param_err("model file", e))
}

/// What [`quantize_file`] produced besides the file.
#[derive(Clone, Debug)]
pub struct Quantized {
    /// The int8 file's quantization parameters (as read back from the written file).
    pub params: QuantParams,
    /// The cross-layer equalization factors applied first (empty without `--equalize`).
    pub gains: Vec<equalize::GroupGains>,
    /// Calibration frames (each run once more for the equalization).
    pub frames: usize,
}

/// What [`quantize_in_memory`] produced.
#[derive(Clone, Debug)]
pub struct InMemory {
    /// The int8 file's bytes.
    pub file: Vec<u8>,
    /// The cross-layer equalization factors applied first (empty without equalization).
    pub gains: Vec<equalize::GroupGains>,
    /// Calibration frames (each run once more for the equalization).
    pub frames: usize,
}

/// Cross-layer equalization settings of [`quantize_file`] (see [`equalize`]).
#[derive(Clone, Debug)]
pub struct EqualizeOptions {
    /// Strength `beta` in `(0, 1]`.
    pub beta: f32,
    /// Largest factor of one channel (>= 1).
    pub max_gain: f32,
    /// Also write the equalized float model here (for studies; same function as the input).
    pub save: Option<std::path::PathBuf>,
}

impl EqualizeOptions {
    /// Strength of the recommended equalization (`slcf quantize` / `slcf eval` default).
    pub const RECOMMENDED_BETA: f32 = 1.0;

    /// The recommended settings: full strength, factors up to [`equalize::MAX_GAIN`]
    /// (models/README.md has the study behind them).
    pub fn recommended() -> Self {
        EqualizeOptions {
            beta: Self::RECOMMENDED_BETA,
            max_gain: equalize::MAX_GAIN,
            save: None,
        }
    }
}

/// Quantizes the float model `source` in memory: optionally equalizes it (the calibration
/// frames run once more for the per-channel ranges), calibrates (collecting what `rounding`
/// needs) and builds the int8 file's bytes.
#[allow(clippy::too_many_arguments)]
pub fn quantize_in_memory(
    source: &ModelFile<'_>,
    data: &Dataset,
    seqs: &[String],
    frames: Option<usize>,
    ranges: &Ranges,
    rounding: Rounding,
    equalize: Option<&EqualizeOptions>,
    mut progress: impl FnMut(&str, u32),
) -> Result<InMemory, QuantizeError> {
    let equalized;
    let (model, gains) = match equalize {
        None => (source.clone(), Vec::new()),
        Some(eq) => {
            let mut probe = equalize::ChannelProbe::new(source.config());
            run_calibration(source, data, seqs, frames, &mut probe, &mut progress)?;
            let gains = equalize::gains(source.config(), &probe, eq.beta, eq.max_gain)?;
            let file = equalize::apply(source, &gains)?;
            if let Some(p) = &eq.save {
                std::fs::write(p, &file).map_err(|source| ModelIoError::Io {
                    path: p.clone(),
                    source,
                })?;
            }
            equalized = AlignedModelBytes::from_slice(&file);
            let m = ModelFile::parse(equalized.as_bytes())
                .map_err(|e| param_err("equalized model", e))?;
            (m, gains)
        }
    };
    let col = calibrate_with(&model, data, seqs, frames, rounding, progress)?;
    let file = quantize_equalized(&model, &col, |id, s| act_range(s, ranges.of(id)), &gains)?;
    Ok(InMemory {
        file,
        gains,
        frames: col.frames,
    })
}

/// `slcf quantize` end to end: load, check, optionally equalize (the calibration frames run
/// once more for the per-channel ranges), calibrate (collecting what `rounding` needs),
/// quantize, write.
#[allow(clippy::too_many_arguments)]
pub fn quantize_file(
    model_path: &Path,
    data: &Dataset,
    seqs: &[String],
    frames: Option<usize>,
    ranges: impl Into<Ranges>,
    rounding: Rounding,
    equalize: Option<&EqualizeOptions>,
    out: &Path,
    progress: impl FnMut(&str, u32),
) -> Result<Quantized, QuantizeError> {
    let loaded = LoadedModel::load(model_path)?;
    let source = loaded.file();
    if source.precision() != Precision::F32 {
        return Err(QuantizeError::NotFloat {
            path: model_path.display().to_string(),
            found: source.precision(),
        });
    }
    let q = quantize_in_memory(
        source,
        data,
        seqs,
        frames,
        &ranges.into(),
        rounding,
        equalize,
        progress,
    )?;
    std::fs::write(out, &q.file).map_err(|source| ModelIoError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let written = LoadedModel::from_bytes(out, AlignedModelBytes::from_slice(&q.file))?;
    let params = written
        .file()
        .quant()
        .copied()
        .ok_or_else(|| param_err("model file", "no quantization parameters"))?;
    Ok(Quantized {
        params,
        gains: q.gains,
        frames: q.frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean squared quantize-dequantize error of `v` under the range `[lo, hi]`.
    fn qmse(v: &[f32], lo: f32, hi: f32) -> f64 {
        let q = act_quant(lo, hi);
        let zp = q.zero_point as f32;
        v.iter()
            .map(|&x| {
                let d = f64::from(((x / q.scale).round() + zp).clamp(-128.0, 127.0) - zp)
                    * f64::from(q.scale)
                    - f64::from(x);
                d * d
            })
            .sum::<f64>()
            / v.len() as f64
    }

    /// A ReLU-like long-tailed sample: exponential values (mean 1, max about 11.5).
    fn heavy_tail() -> ActStats {
        let mut s = ActStats {
            min: 0.0,
            max: 0.0,
            ..Default::default()
        };
        let mut x = 1u64;
        for _ in 0..100_000u32 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (x >> 40) as f32 / (1u64 << 24) as f32;
            let v = -(1.0 - u).ln();
            s.sample.push(v);
            s.max = s.max.max(v);
            s.count += 1;
        }
        s
    }

    #[test]
    fn mse_range_clips_a_long_tail_and_beats_minmax() {
        let s = heavy_tail();
        let (lo, hi) = act_range(&s, Estimator::Mse);
        assert_eq!(lo, 0.0, "a ReLU range keeps 0 as its lower bound");
        assert!(
            hi < 0.97 * s.max,
            "the tail is clipped: hi {hi}, max {}",
            s.max
        );
        let (mlo, mhi) = act_range(&s, Estimator::MinMax);
        let (e_mse, e_minmax) = (qmse(&s.sample, lo, hi), qmse(&s.sample, mlo, mhi));
        assert!(
            e_mse < 0.95 * e_minmax,
            "mse {e_mse:e} should beat minmax {e_minmax:e} by 5 % on a long tail"
        );
    }

    #[test]
    fn mse_range_of_a_uniform_sample_is_nearly_the_full_range() {
        let mut s = ActStats {
            min: -1.0,
            max: 3.0,
            ..Default::default()
        };
        s.sample = (0..4001).map(|i| -1.0 + i as f32 / 1000.0).collect();
        let (lo, hi) = act_range(&s, Estimator::Mse);
        assert!(lo <= 0.0 && hi >= 0.0);
        assert!((0.97..=1.0).contains(&(hi / 3.0)), "hi {hi}");
        assert!((0.97..=1.0).contains(&(lo / -1.0)), "lo {lo}");
    }

    #[test]
    fn mse_range_without_a_sample_falls_back_to_min_max() {
        let s = ActStats {
            min: 0.5,
            max: 2.0,
            ..Default::default()
        };
        assert_eq!(act_range(&s, Estimator::Mse), (0.0, 2.0));
    }
}
