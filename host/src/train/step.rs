//! One training step: the burn-in prefix, the forward of the pair, the losses of both frames
//! (and the auxiliary and distillation terms).

use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use slcf_core::config::Config;

use super::fake_quant::FakeQuant;
use super::fast::loss::LossTargets;
use super::fast::{loss_op, OpSet};
use super::frame::{frame_tensors, lateral_labels, Augment, PreparedFrame};
use super::loss::{agreement_kl_weighted, geo_scal, sem_scal, weighted_ce, Targets};
use super::net::SlcfNet;
use super::prepare::warp_maps;
use super::schedule::burn_in_len;
use super::validate::argmax_labels;

/// The burn-in of one step (see [`TrainOptions::burn_in`] and
/// [`TrainOptions::burn_in_init`]): draws `k` from `rng` (nothing drawn when `burn_in` is 0),
/// runs frames
/// `first-k .. first-1` of `seq` from the initial state without keeping their graph, and returns
/// `k` with the warp maps from frame `first-1` to `first` and the detached hidden states to
/// warp (`None` when `k` is 0: the pair then starts from the initial state). A gap in the frame
/// numbers shortens the prefix to the frames after it.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub(crate) fn burn_in_state(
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

/// Runs frames `first-k .. first-1` of `seq` from the initial state without keeping their
/// graph (fake-quantized with `q`), and returns their detached hidden states, to be warped into
/// frame `first` (`None` when `k` is 0).
#[allow(clippy::too_many_arguments)]
pub(crate) fn burn_in_run(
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
pub(crate) fn distill_kl(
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

pub(crate) fn logits2(out: &Tensor<5>) -> Tensor<2> {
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
/// ([`lateral_labels`], augmented with the image by `aug`); cells without a labelled pixel
/// are ignored. `None` when the network has no head or a map's size does not match its labels.
pub fn aux_loss(
    cfg: &Config,
    out: &super::net::FrameOutput,
    f: &PreparedFrame,
    aug: &Augment,
    class_weight: &[f32],
    device: &Device,
) -> Option<Tensor<1>> {
    if out.aux.len() != 3 {
        return None;
    }
    let mut sum: Option<Tensor<1>> = None;
    for (s, logits) in out.aux.iter().enumerate() {
        let [_, c, h, w] = logits.dims();
        let labels = lateral_labels(cfg, f, s, aug);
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

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::SLCF_S;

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
