//! Quantization-aware training: the fake-quant ranges refreshed from the current weights and
//! the fake-quant / float label agreement.

use burn::tensor::Device;
use slcf_core::config::Config;

use super::error::TrainError;
use super::fake_quant::{Agreement, FakeQuant};
use super::frame::PreparedFrame;
use super::net::SlcfNet;
use super::options::TrainOptions;
use super::validate::{argmax_labels, run_sequence_q, to_full};

/// QAT: re-calibrates the activation ranges for the current weights, so that the fake
/// quantization follows the weights as they move: exports `net` to `out/qat-ranges.f32.slcf`,
/// quantizes it as `slcf quantize` does (recommended estimator; nearest rounding and the first
/// [`QAT_CALIB_FRAMES`] frames of each training sequence, to keep it short) into
/// `out/model.int8.slcf`, and reads the ranges back.
pub(crate) fn refresh_ranges(
    o: &TrainOptions,
    cfg: &Config,
    net: &SlcfNet,
) -> Result<FakeQuant, TrainError> {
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
/// (per sequence, per frame, 1:1 grid: [`validate_labels`](super::validate::validate_labels)'s) on the validation sequences;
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
