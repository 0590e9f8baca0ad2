//! The float reference: burn's forward pass of a float model on real frames.
//!
//! [`reference_frames`] is what the core-f32-vs-burn test uses: it runs prepared frames in order
//! (learned initial state on the first, warped hidden states after) on the CPU backend and
//! returns, per frame, the class logits at L1 (`[classes][L1]`, f32, flat `[c][x][y][z]`) and
//! the new hidden states h1 (`[ch0][L1]`) and h2 (`[ch1][L2]`).

use std::path::Path;

use burn::tensor::Device;
use slcf_core::config::Config;

use super::error::TrainError;
use super::eval::{EvalAcc, Scores};
use super::export::load_slcf;
use super::frame::PreparedFrame;
use super::net::{tensor_vec, SlcfNet};
use super::prepare::{load_sequence, open_dataset};
use super::validate::{argmax_labels, eval_frame_tensors, to_full};

/// Burn's outputs of one frame.
#[derive(Clone, Debug)]
pub struct RefFrame {
    /// Class logits `[classes][L1]`.
    pub logits: Vec<f32>,
    /// New hidden state h1 `[ch0][L1]`.
    pub h1: Vec<f32>,
    /// New hidden state h2 `[ch1][L2]`.
    pub h2: Vec<f32>,
    /// Argmax labels at L1.
    pub labels: Vec<u8>,
}

/// Runs `net` over `frames` in order and returns the logits and hidden states of every frame.
pub fn reference_frames(
    net: &SlcfNet,
    cfg: &Config,
    frames: &[PreparedFrame],
    device: &Device,
) -> Vec<RefFrame> {
    let mut out = Vec::new();
    let mut prev = None;
    for i in 0..frames.len() {
        let ft = eval_frame_tensors(cfg, frames, i, true, device);
        let o = net.forward(cfg, &ft, prev.take());
        out.push(RefFrame {
            logits: tensor_vec(o.logits.to_data()),
            h1: tensor_vec(o.h1.to_data()),
            h2: tensor_vec(o.h2.to_data()),
            labels: argmax_labels(&o.logits),
        });
        prev = Some((o.h1, o.h2));
    }
    out
}

/// Label statistics of one frame of a reference run.
#[derive(Clone, Debug)]
pub struct FrameStats {
    /// Frame number.
    pub frame: u32,
    /// L1 voxels.
    pub voxels: usize,
    /// L1 voxels predicted non-empty.
    pub occupied: usize,
    /// Voxels per predicted class.
    pub histogram: Vec<usize>,
}

/// The result of `slcf reference`.
#[derive(Clone, Debug)]
pub struct ReferenceRun {
    /// Sequence name.
    pub seq: String,
    /// Per-frame statistics.
    pub frames: Vec<FrameStats>,
    /// Scores in the FoV (1:1, accumulated-GT).
    pub fov: Scores,
    /// Scores on the full grid.
    pub full: Scores,
}

/// Loads a float model and runs it over a sequence (CPU backend).
pub fn reference(
    model: &Path,
    data: &Path,
    seq: &str,
    max_frames: Option<usize>,
    cache: &Path,
) -> Result<ReferenceRun, TrainError> {
    let device = Device::flex();
    // The float reference is burn's own forward, independent of the fast training ops.
    let (net, cfg) = load_slcf(model, &device)?;
    let net = net.with_ops(super::fast::OpSet::Burn);
    let ds = open_dataset(data)?;
    let frames = load_sequence(&cfg, &ds, seq, max_frames, cache)?;
    let refs = reference_frames(&net, &cfg, &frames, &device);
    let mut acc = EvalAcc::default();
    let mut stats = Vec::new();
    for (f, r) in frames.iter().zip(&refs) {
        let mut hist = vec![0usize; cfg.classes as usize];
        for &l in &r.labels {
            if let Some(h) = hist.get_mut(l as usize) {
                *h += 1;
            }
        }
        stats.push(FrameStats {
            frame: f.frame,
            voxels: r.labels.len(),
            occupied: r.labels.len() - hist[0],
            histogram: hist,
        });
        super::validate::score(&mut acc, &to_full(&cfg, &r.labels), f)?;
    }
    let (fov, full) = acc.scores();
    Ok(ReferenceRun {
        seq: seq.to_string(),
        frames: stats,
        fov,
        full,
    })
}
