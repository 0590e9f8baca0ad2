//! Validation: running the network over a sequence, the labels it gives, their scores against
//! the ground truth, the baselines and the empty-bias calibration.

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use slcf_core::config::Config;

use super::error::TrainError;
use super::eval::{EvalAcc, Scores};
use super::fake_quant::FakeQuant;
use super::frame::{frame_tensors, Augment, PreparedFrame};
use super::net::{tensor_vec, FrameTensors, SlcfNet};
use super::prepare::warp_maps;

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
    for i in 0..frames.len() {
        let ft = eval_frame_tensors(cfg, frames, i, prev.is_some(), device);
        let out = net.forward_q(cfg, &ft, prev.take(), q);
        each(i, &out.logits);
        prev = Some((out.h1, out.h2));
    }
}

/// The network inputs of `frames[i]` in an evaluation run (no augmentation), with the warp maps
/// from `frames[i - 1]` when `carried` (a hidden state comes from that frame).
pub(crate) fn eval_frame_tensors(
    cfg: &Config,
    frames: &[PreparedFrame],
    i: usize,
    carried: bool,
    device: &Device,
) -> FrameTensors {
    let maps = if i > 0 && carried {
        Some(warp_maps(cfg, &frames[i - 1], &frames[i]))
    } else {
        None
    };
    frame_tensors(
        cfg,
        &frames[i],
        &Augment::NONE,
        maps.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
        device,
    )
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

/// Adds `pred` of frame `f` to `acc`, the error naming the frame.
pub(crate) fn score(acc: &mut EvalAcc, pred: &[u8], f: &PreparedFrame) -> Result<(), TrainError> {
    acc.add(pred, &f.labels_full, &f.fov_full)
        .map_err(|source| TrainError::Metrics {
            seq: f.seq.clone(),
            frame: f.frame,
            source,
        })
}

/// Evaluates `net` on the validation sequences (1:1, accumulated-GT) in the FoV and full grid.
pub fn validate(
    net: &SlcfNet,
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    device: &Device,
) -> Result<(Scores, Scores), TrainError> {
    Ok(validate_labels(net, cfg, val, device)?.0)
}

/// Predicted labels per sequence, per frame (1:1 grid).
pub type SeqLabels = Vec<Vec<Vec<u8>>>;

/// [`validate`], also returning the predicted labels (per sequence, per frame, 1:1 grid) for
/// [`qat_agreement`](super::qat::qat_agreement).
pub fn validate_labels(
    net: &SlcfNet,
    cfg: &Config,
    val: &[Vec<PreparedFrame>],
    device: &Device,
) -> Result<((Scores, Scores), SeqLabels), TrainError> {
    let mut acc = EvalAcc::default();
    let mut labels = Vec::new();
    for seq in val {
        let mut preds = Vec::new();
        let mut failed = Ok(());
        run_sequence(net, cfg, seq, device, |i, logits| {
            let pred = to_full(cfg, &argmax_labels(logits));
            if failed.is_ok() {
                if let Some(f) = seq.get(i) {
                    failed = score(&mut acc, &pred, f);
                }
            }
            preds.push(pred);
        });
        failed?;
        labels.push(preds);
    }
    Ok((acc.scores(), labels))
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
) -> Result<Vec<(String, Scores, Scores)>, TrainError> {
    let mut empty = EvalAcc::default();
    let mut occ = EvalAcc::default();
    let mut ceiling = EvalAcc::default();
    for f in val.iter().flatten() {
        let l1: Vec<u8> = f
            .labels_l1
            .iter()
            .map(|&l| if l == 255 { 0 } else { l })
            .collect();
        score(&mut ceiling, &to_full(cfg, &l1), f)?;
        let zeros = vec![0u8; f.labels_full.len()];
        score(&mut empty, &zeros, f)?;
        let p: Vec<u8> = f
            .scan_occ
            .iter()
            .map(|&o| if o != 0 { top_class } else { 0 })
            .collect();
        score(&mut occ, &p, f)?;
    }
    let line = |name: String, acc: &EvalAcc| {
        let (fov, full) = acc.scores();
        (name, fov, full)
    };
    Ok(vec![
        line("all-empty".into(), &empty),
        line(format!("single-scan occupancy labelled {top_class}"), &occ),
        line(
            format!("(ceiling) L1 ground truth upsampled x{}", cfg.grid_scale(0)),
            &ceiling,
        ),
    ])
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
