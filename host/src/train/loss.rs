//! The training losses, written with masks (no boolean indexing) so that they differentiate
//! through burn's autodiff:
//!
//! - class-weighted cross-entropy with ignore label 255 ([`weighted_ce`]); burn's own
//!   cross-entropy indexes the label before masking, so 255 is replaced by 0 on the host and the
//!   voxel is removed by a 0 weight;
//! - MonoScene's scene-class affinity losses [`sem_scal`] and [`geo_scal`] (Cao & de Charette,
//!   CVPR 2022), `BCE(x, 1) = -ln x` of precision, recall and specificity;
//! - the inter-frame consistency loss ([`consistency`]): cross-entropy of the current frame's
//!   logits against the warped previous prediction, in the overlap;
//! - the quantization agreement loss ([`agreement_kl`]): KL divergence of the fake-quantized
//!   forward's class distribution from the float forward's (QAT).
//!
//! All functions take logits `[C, L]` (one frame, voxels flattened) and host-prepared target
//! tensors ([`Targets`]).

use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Smallest probability fed to `-ln` (PyTorch's BCE clamps the log at -100; this is gentler).
const EPS: f32 = 1e-6;

/// Per-frame target tensors at L1, built once on the host from the u8 labels.
#[derive(Clone, Debug)]
pub struct Targets {
    /// Labels with 255 replaced by 0, `[1, L]`.
    pub label: Tensor<2, Int>,
    /// Per-voxel CE weight: `class_weight[label]`, 0 where the label is 255, `[1, L]`.
    pub ce_weight: Tensor<2>,
    /// 1 where the label is known (not 255), `[1, L]`.
    pub known: Tensor<2>,
    /// One-hot of the known labels `[C, L]` (all-zero columns where 255).
    pub onehot: Tensor<2>,
    /// Classes present in this frame (1/0), `[C]` as host floats.
    pub present: Vec<f32>,
    /// Voxels per class in this frame, `[C]` as host floats.
    pub class_count: Vec<f32>,
    /// Known voxels in this frame.
    pub known_count: f32,
}

impl Targets {
    /// Builds the targets of one frame from its L1 labels (0..C or 255) and the class weights.
    pub fn new(labels: &[u8], class_weight: &[f32], device: &Device) -> Targets {
        let c = class_weight.len();
        let l = labels.len();
        let mut lab = Vec::with_capacity(l);
        let mut w = Vec::with_capacity(l);
        let mut known = Vec::with_capacity(l);
        let mut onehot = vec![0f32; c * l];
        let mut count = vec![0f32; c];
        for (i, &y) in labels.iter().enumerate() {
            let k = y as usize;
            if k < c {
                lab.push(k as i64);
                w.push(class_weight[k]);
                known.push(1f32);
                onehot[k * l + i] = 1.0;
                count[k] += 1.0;
            } else {
                lab.push(0);
                w.push(0.0);
                known.push(0.0);
            }
        }
        let known_count = count.iter().sum();
        Targets {
            label: Tensor::from_data(TensorData::new(lab, [1, l]), device),
            ce_weight: Tensor::from_data(TensorData::new(w, [1, l]), device),
            known: Tensor::from_data(TensorData::new(known, [1, l]), device),
            onehot: Tensor::from_data(TensorData::new(onehot, [c, l]), device),
            present: count
                .iter()
                .map(|&n| if n > 0.0 { 1.0 } else { 0.0 })
                .collect(),
            class_count: count,
            known_count,
        }
    }
}

/// Class-weighted mean cross-entropy over known voxels (PyTorch's `weight=`, `ignore_index=255`
/// convention: `sum w_i * nll_i / sum w_i`). `logits`: `[C, L]`.
pub fn weighted_ce(logits: Tensor<2>, t: &Targets) -> Tensor<1> {
    let logp = log_softmax(logits, 0);
    let picked = logp.gather(0, t.label.clone()); // [1, L]
    let num = picked.mul(t.ce_weight.clone()).sum().neg();
    let den = t.ce_weight.clone().sum().clamp_min(EPS);
    num.div(den)
}

fn neg_ln(x: Tensor<1>) -> Tensor<1> {
    x.clamp(EPS, 1.0).log().neg()
}

/// MonoScene's `sem_scal_loss`: for each class present in the target, BCE of the soft
/// precision, recall and specificity against 1, averaged over the present classes.
pub fn sem_scal(logits: Tensor<2>, t: &Targets) -> Tensor<1> {
    let device = logits.device();
    let [c, _] = logits.dims();
    let p = softmax(logits, 0).mul(t.known.clone()); // [C, L], 0 on unknown voxels
    let nom = p.clone().mul(t.onehot.clone()).sum_dim(1).reshape([c]); // sum p*t
    let sum_p = p.clone().sum_dim(1).reshape([c]);
    let cnt = Tensor::<1>::from_data(TensorData::new(t.class_count.clone(), [c]), &device);
    let neg_cnt: Vec<f32> = t.class_count.iter().map(|&n| t.known_count - n).collect();
    let neg_cnt_t = Tensor::<1>::from_data(TensorData::new(neg_cnt.clone(), [c]), &device);
    // sum (1 - p) (1 - t) over known voxels = known - sum p - sum t + sum p t
    let spec_num = neg_cnt_t.clone() - sum_p.clone() + nom.clone();
    let precision = nom.clone().div(sum_p.clamp_min(EPS));
    let recall = nom.div(cnt.clamp_min(1.0));
    let specificity = spec_num.div(neg_cnt_t.clamp_min(1.0));
    let present = Tensor::<1>::from_data(TensorData::new(t.present.clone(), [c]), &device);
    let has_neg: Vec<f32> = neg_cnt
        .iter()
        .map(|&n| if n > 0.0 { 1.0 } else { 0.0 })
        .collect();
    let has_neg = Tensor::<1>::from_data(TensorData::new(has_neg, [c]), &device);
    let per_class = neg_ln(precision) + neg_ln(recall) + neg_ln(specificity).mul(has_neg);
    let n_present: f32 = t.present.iter().sum();
    per_class.mul(present).sum().div_scalar(n_present.max(1.0))
}

/// MonoScene's `geo_scal_loss`: BCE of the soft precision, recall and specificity of
/// "non-empty" (class != 0) against 1, over known voxels.
pub fn geo_scal(logits: Tensor<2>, t: &Targets) -> Tensor<1> {
    let p = softmax(logits, 0);
    let empty = p.narrow(0, 0, 1).mul(t.known.clone()); // [1, L]
    let nonempty = t.known.clone() - empty.clone(); // (1 - p0) on known voxels
    let tgt_nonempty = t.known.clone() - t.onehot.clone().narrow(0, 0, 1); // 1 where label in 1..C
    let n_nonempty = t.known_count - t.class_count.first().copied().unwrap_or(0.0);
    let n_empty = t.known_count - n_nonempty;
    let inter = nonempty.clone().mul(tgt_nonempty.clone()).sum();
    let precision = inter.clone().div(nonempty.sum().clamp_min(EPS));
    let recall = inter.div_scalar(n_nonempty.max(1.0));
    let tgt_empty = t.known.clone() - tgt_nonempty;
    let spec = empty.mul(tgt_empty).sum().div_scalar(n_empty.max(1.0));
    neg_ln(precision) + neg_ln(recall) + neg_ln(spec)
}

/// Inter-frame consistency: mean cross-entropy of `logits` `[C, L]` against `pseudo` (the
/// previous frame's argmax warped into this frame, `[1, L]`), over the voxels where
/// `overlap` `[1, L]` is 1. The target carries no gradient.
pub fn consistency(logits: Tensor<2>, pseudo: Tensor<2, Int>, overlap: Tensor<2>) -> Tensor<1> {
    let logp = log_softmax(logits, 0);
    let picked = logp.gather(0, pseudo);
    let den = overlap.clone().sum().clamp_min(1.0);
    picked.mul(overlap).sum().neg().div(den)
}

/// Quantization agreement: the mean over voxels of `KL(p_float || p_quant)`, the float
/// forward's class distribution (`teacher`, detached here: the float side is trained by the
/// task loss alone) against the fake-quantized forward's (`student`), both logits `[C, L]`.
/// Zero when the two agree exactly; it pulls the int8 simulation towards the float labels,
/// hardest where the float forward is confident.
pub fn agreement_kl(teacher: Tensor<2>, student: Tensor<2>) -> Tensor<1> {
    let [_, l] = teacher.dims();
    kl_per_voxel(teacher, student)
        .sum()
        .div_scalar(l.max(1) as f32)
}

/// [`agreement_kl`] as a weighted mean over voxels: `sum_v w(v) KL_v / sum_v w(v)`, with
/// `weight` `[1, L]` (>= 0; no gradient), so that distillation can spend its effort where the
/// agreement is measured (the camera FoV, the voxels the teacher calls occupied). Zero when
/// every weight is 0.
pub fn agreement_kl_weighted(
    teacher: Tensor<2>,
    student: Tensor<2>,
    weight: Tensor<2>,
) -> Tensor<1> {
    let den = weight.clone().sum().clamp_min(1e-12);
    kl_per_voxel(teacher, student).mul(weight).sum().div(den)
}

/// `KL(p_teacher || p_student)` of each voxel, `[1, L]`, the teacher detached.
fn kl_per_voxel(teacher: Tensor<2>, student: Tensor<2>) -> Tensor<2> {
    let t = teacher.detach();
    let p = softmax(t.clone(), 0);
    let logp = log_softmax(t, 0);
    let logq = log_softmax(student, 0);
    p.mul(logp - logq).sum_dim(0)
}

/// Class weights from voxel counts: MonoScene's `1 / ln(count + 0.001)` raised to `power`
/// (1 = MonoScene; larger widens the spread between frequent and rare classes); classes never
/// seen get weight 0 (they never appear as a target, so the value is unused).
pub fn class_weights(counts: &[u64], power: f32) -> Vec<f32> {
    counts
        .iter()
        .map(|&n| {
            if n < 2 {
                0.0
            } else {
                (1.0 / ((n as f64) + 0.001).ln()).powf(f64::from(power)) as f32
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t2(v: Vec<f32>, c: usize, l: usize) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v, [c, l]), &Device::flex())
    }

    fn scalar(t: Tensor<1>) -> f32 {
        super::super::net::tensor_vec(t.into_data())[0]
    }

    #[test]
    fn class_weight_power_widens_the_spread_and_one_is_monoscene() {
        let counts = [0, 1, 1_000, 10_000_000];
        let w1 = class_weights(&counts, 1.0);
        assert_eq!(w1[..2], [0.0, 0.0]);
        assert!((w1[2] - 1.0 / 1000.001f32.ln()).abs() < 1e-7);
        let w3 = class_weights(&counts, 3.0);
        assert!((w3[2] - w1[2].powi(3)).abs() < 1e-7);
        // The rare/frequent ratio is cubed.
        let (r1, r3) = (w1[2] / w1[3], w3[2] / w3[3]);
        assert!((r3 - r1.powi(3)).abs() < 1e-4 * r3, "{r1} {r3}");
        assert_eq!(class_weights(&counts, 0.0)[2..], [1.0, 1.0]);
    }

    #[test]
    fn agreement_kl_is_zero_for_equal_logits_and_matches_a_hand_computed_case() {
        // Two classes, two voxels (columns).
        let a = t2(vec![0.0, 2.0, 0.0, -1.0], 2, 2);
        assert!(scalar(agreement_kl(a.clone(), a)).abs() < 1e-6);
        // Voxel 0: p = (0.5, 0.5), q = softmax(0, ln 3) = (0.25, 0.75):
        // KL = 0.5 ln(0.5 / 0.25) + 0.5 ln(0.5 / 0.75). Voxel 1: equal logits, KL 0.
        let teacher = t2(vec![0.0, 1.0, 0.0, 1.0], 2, 2);
        let student = t2(vec![0.0, 1.0, 3f32.ln(), 1.0], 2, 2);
        let want = (0.5 * (2f64).ln() + 0.5 * (0.5f64 / 0.75).ln()) / 2.0;
        let got = scalar(agreement_kl(teacher.clone(), student.clone()));
        assert!((f64::from(got) - want).abs() < 1e-6, "{got} vs {want}");
        // Weighted: weight 3 on voxel 0, 1 on voxel 1 -> 3 KL_0 / 4; all weight on the
        // agreeing voxel -> 0; no weight at all -> 0.
        let w = |a: f32, b: f32| t2(vec![a, b], 1, 2);
        let kl0 = 2.0 * want;
        let got = scalar(agreement_kl_weighted(
            teacher.clone(),
            student.clone(),
            w(3.0, 1.0),
        ));
        assert!(
            (f64::from(got) - 0.75 * kl0).abs() < 1e-6,
            "{got} vs {}",
            0.75 * kl0
        );
        let got = scalar(agreement_kl_weighted(
            teacher.clone(),
            student.clone(),
            w(0.0, 1.0),
        ));
        assert!(got.abs() < 1e-7, "{got}");
        assert!(scalar(agreement_kl_weighted(teacher, student, w(0.0, 0.0))).abs() < 1e-7);
    }
}
