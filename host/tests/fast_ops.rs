//! The fast training ops (`train::fast`) against burn's own: the fused conv's
//! forward and its gradients with respect to the input, weights and bias equal burn's
//! `conv2d`/`conv3d` (+ ReLU) under autodiff on random shapes and on SLCF-S's layer shapes;
//! SLCF-S as a whole with [`OpSet::Fast`] equals it with [`OpSet::Burn`] on two real frames
//! (logits, loss and every parameter gradient; c0's op by op, see that test); the fused frame
//! loss equals burn's weighted CE + sem_scal + geo_scal with its gradient; and 20 training
//! steps with either op set give the same loss curve.
//!
//! Every op comparison is a relative L2 error `||fast - burn|| / ||burn||` (in f64) against
//! 1e-4: float noise from a different summation order is ~1e-6 here, a wrong index or a
//! missed term is far above it.
#![cfg(feature = "train")]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::module::Param;
use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, conv3d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Gradients, Int, Tensor, TensorData};
use slcf_core::config::{Config, LayerId, LAYERS};
use slcf_host::train::fast::conv::{layer_geom, ConvGeom};
use slcf_host::train::fast::loss::LossTargets;
use slcf_host::train::fast::{conv_op, loss_op, OpSet};
use slcf_host::train::frame::{frame_tensors, Augment, PreparedFrame};
use slcf_host::train::loss::{class_weights, geo_scal, sem_scal, weighted_ce, Targets};
use slcf_host::train::net::{tensor_vec, up2, Conv2, Conv3, FrameOutput, FrameTensors, SlcfNet};
use slcf_host::train::prepare::{load_sequence, open_dataset, warp_maps};
use slcf_host::train::step::frame_loss;
use slcf_host::train::{train, Device, TrainOptions};

/// The tolerance of every op comparison (relative L2), from the issue.
const TOL: f64 = 1e-4;

/// The kitti-mini root (`$SLCF_KITTI_ROOT`, else `../../shared/kitti-mini` beside the
/// workspace), or `None` after printing (and logging) why (the test then skips; `CI=true` makes
/// it fail). The same as `tests/train.rs`.
#[path = "fast_ops/cases.rs"]
mod cases;
mod common;
#[path = "fast_ops/frames.rs"]
mod frames;
use cases::*;
use common::Tmp;
use frames::*;

fn kitti_root() -> Option<PathBuf> {
    common::kitti_root("fast_ops")
}

/// The prepared-frame cache shared with `tests/train.rs`.
fn cache() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("slcf-cache")
}

/// SplitMix64: a small deterministic RNG (no new dependency).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        slcf_core::kernels::conformance::splitmix64(&mut self.0)
    }
    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in `[-1, 1)`.
    fn sym(&mut self) -> f32 {
        2.0 * self.unit() - 1.0
    }
    /// Uniform in `lo..=hi`.
    fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next() % (hi - lo + 1) as u64) as usize
    }
    fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.sym()).collect()
    }
}

/// `||a - b|| / ||b||` in f64 (`||a||` when `b` is all zero: a ReLU whose outputs are all
/// cut has zero gradients, and the fast op's must be zero too); panics when the lengths differ.
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    let (mut d, mut n) = (0f64, 0f64);
    for (&x, &y) in a.iter().zip(b) {
        d += (f64::from(x) - f64::from(y)).powi(2);
        n += f64::from(y).powi(2);
    }
    if n == 0.0 {
        return d.sqrt();
    }
    (d / n).sqrt()
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    tensor_vec(t.into_data())
}

fn grad<const D: usize>(t: &Tensor<D>, grads: &Gradients) -> Option<Vec<f32>> {
    t.grad(grads).map(vals)
}

/// The fast conv (2D and 3D; kernels 1 and 3; strides 1, 2, 3; paddings 0, 1, 2;
/// dilations 1, 2; with and without ReLU; random odd and even sizes and channel counts)
/// against burn's conv + ReLU under autodiff: forward and the gradients of `sum(y * r)` with
/// respect to the input, the weights and the bias.
#[test]
fn conv_op_matches_burn_on_random_shapes() {
    let mut rng = Rng(18);
    let mut cases = Vec::new();
    for n in [3, 2] {
        for k in [1, 3] {
            for s in [1, 2, 3] {
                for p in [0, 1, 2] {
                    for d in [1, 2] {
                        for relu in [false, true] {
                            let span: usize = d * (k - 1) + 1;
                            // Spatial sizes 2..=9 (3D) / 3..=13 (2D), at least the kernel span.
                            let hi = if n == 3 { 9 } else { 13 };
                            let inp: Vec<usize> = (0..n)
                                .map(|_| rng.range(2, hi).max(span.saturating_sub(2 * p)))
                                .collect();
                            cases.push(Case {
                                cin: rng.range(1, 5),
                                cout: rng.range(1, 6),
                                inp,
                                k,
                                spd: [s, p, d],
                                relu,
                                x_grad: true,
                            });
                        }
                    }
                }
            }
        }
    }
    // Larger channel counts and extents, past the kernels' tiles and channel blocks.
    for (cin, cout, inp, k, spd, relu) in [
        (8, 16, vec![21, 17, 9], 3, [2, 1, 1], true),
        (16, 16, vec![13, 11, 7], 3, [1, 2, 2], true),
        (24, 8, vec![19, 15, 5], 1, [1, 0, 1], false),
        (3, 16, vec![47, 63], 3, [2, 1, 1], true),
        (16, 24, vec![25, 33], 3, [2, 1, 1], true),
        (32, 8, vec![12, 39], 1, [1, 0, 1], false),
    ] {
        cases.push(Case {
            cin,
            cout,
            inp,
            k,
            spd,
            relu,
            x_grad: true,
        });
    }
    // The input without a gradient (the network's image), 2D and 3D.
    for n in [2, 3] {
        for (k, s, p, d) in [(3, 2, 1, 1), (3, 1, 2, 2), (1, 1, 0, 1)] {
            cases.push(Case {
                cin: 3,
                cout: 4,
                inp: vec![7; n],
                k,
                spd: [s, p, d],
                relu: true,
                x_grad: false,
            });
        }
    }
    let mut bad = Vec::new();
    let mut dead = 0;
    for c in &cases {
        let (b, d) = check_case(c, &mut rng);
        bad.extend(b);
        dead += usize::from(d);
    }
    assert!(
        bad.is_empty(),
        "{} of {} cases fail:\n{}",
        bad.len(),
        cases.len(),
        bad.join("\n")
    );
    eprintln!(
        "{} conv cases within {TOL:e} ({dead} with every output cut by the ReLU)",
        cases.len()
    );
    assert!(
        dead * 10 < cases.len(),
        "{dead} of {} cases are all zero",
        cases.len()
    );
}

/// The fast conv against burn's at each of SLCF-S's real layer shapes (`c0 .. cls`, from
/// [`layer_geom`]), on random inputs: forward and every gradient, as in
/// [`conv_op_matches_burn_on_random_shapes`].
#[test]
fn conv_op_matches_burn_on_slcf_s_layer_shapes() {
    let cfg = TrainOptions::new(PathBuf::new(), PathBuf::new(), 1).config();
    let mut rng = Rng(0x5C1F);
    let mut bad = Vec::new();
    for id in LAYERS {
        let spec = cfg.conv(id);
        let g = layer_geom(&cfg, id).unwrap();
        let c = Case {
            cin: spec.cin,
            cout: spec.cout,
            inp: if spec.dims == 2 {
                g.inp[1..].to_vec()
            } else {
                g.inp.to_vec()
            },
            k: spec.k,
            spd: [spec.stride, spec.pad, spec.dil],
            relu: spec.relu,
            // The image into c0 carries no gradient.
            x_grad: id != LayerId::C0,
        };
        let (b, dead) = check_case(&c, &mut rng);
        assert!(!dead, "{}: every output cut", id.name());
        bad.extend(b.into_iter().map(|e| format!("{}: {e}", id.name())));
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// SLCF-S with the fast ops against burn's on two real consecutive frames of seq 00 (frame 0
/// from the learned initial state, frame 1 from its warped state), as one training step
/// computes them: the logits of both frames, the step loss (mean of the two frame losses on
/// the real labels and class weights) and the gradient of every parameter. This runs every
/// real layer shape (c0..c3, lat1..3, e1..cls) on real data.
///
/// c0's weight and bias gradients are checked op by op instead of end to end. On real
/// frames they are ill-conditioned sums: over c0's 185 x 610 outputs of correlated image
/// values and gradients that mostly cancel (`||sum |g||| / ||sum g||` ~ 60 for the bias on
/// these frames), so the ~1e-6 by which the two op sets' gradients at c0's output differ
/// (float noise, checked here) becomes ~2e-4 in c0's gradients, fast against burn; each op
/// set's own c0 gradient is within ~1e-7 (fast) and ~4e-6 (burn) of the exact one for its
/// input. So the test reads, from a run with c0's outputs as leaves (the forward after c0
/// copied here, checked to give the same loss and gradients as the network's own), c0's
/// output and the gradient at it per op set, and checks: those two fast against burn, and
/// each op set's c0 gradient against the same sum in f64 from its own image, output and
/// gradient (burn's check validates the f64 sum), all within 1e-4.
#[test]
fn slcf_s_with_fast_ops_matches_burn_on_real_frames() {
    let Some(root) = kitti_root() else { return };
    let pair = RealPair::load(&root);
    let t0 = std::time::Instant::now();
    let fast = pair.step(OpSet::Fast);
    let t1 = std::time::Instant::now();
    let burn = pair.step(OpSet::Burn);
    eprintln!(
        "one step on two frames: fast ops {:.2} s, burn {:.2} s",
        (t1 - t0).as_secs_f64(),
        t1.elapsed().as_secs_f64()
    );
    let (fsplit, fc0) = pair.step_from_c0(OpSet::Fast);
    let (bsplit, bc0) = pair.step_from_c0(OpSet::Burn);

    let mut bad = Vec::new();
    let mut report = Vec::new();
    let mut split_worst = 0f64;
    let mut cmp = |what: &str, a: &[f32], b: &[f32], tol: f64| {
        let e = rel_l2(a, b);
        if what.starts_with("split ") {
            split_worst = split_worst.max(e);
        } else {
            report.push(format!("{what} {e:.1e}"));
        }
        if e.is_nan() || e > tol {
            bad.push(format!("{what}: rel L2 {e:.3e} (tolerance {tol:e})"));
        }
    };
    let get = |s: &Step, name: &str| {
        s.params
            .iter()
            .find(|p| p.0 == name)
            .and_then(|p| p.1.clone())
            .unwrap_or_else(|| panic!("{name}: no gradient"))
    };
    // The split runs are the network's own (same ops in the same order) with c0 outside
    // the graph: the same within 1e-6 (the fast weight gradients' parallel sums are not
    // bitwise reproducible).
    let same = 1e-6;
    for (tag, split, whole) in [("fast", &fsplit, &fast), ("burn", &bsplit, &burn)] {
        cmp(
            &format!("split {tag}: loss"),
            &split.loss,
            &whole.loss,
            same,
        );
        for i in 0..2 {
            let what = format!("split {tag}: logits {i}");
            cmp(&what, &split.logits[i], &whole.logits[i], same);
        }
        for (name, _) in whole.params.iter().filter(|p| !p.0.starts_with("c0.")) {
            let what = format!("split {tag}: {name}");
            cmp(&what, &get(split, name), &get(whole, name), same);
        }
    }
    // Fast against burn, end to end.
    cmp("logits frame 0", &fast.logits[0], &burn.logits[0], TOL);
    cmp("logits frame 1", &fast.logits[1], &burn.logits[1], TOL);
    cmp("loss", &fast.loss, &burn.loss, TOL);
    assert_eq!(fast.params.len(), burn.params.len());
    for (name, _) in burn.params.iter().filter(|p| !p.0.starts_with("c0.")) {
        cmp(name, &get(&fast, name), &get(&burn, name), TOL);
    }
    // c0: its output and the gradient at it, fast against burn; each op set's c0 gradient
    // against the f64 sum from its own inputs.
    for i in 0..2 {
        cmp(&format!("c0 output {i}"), &fc0[i].1, &bc0[i].1, TOL);
        cmp(
            &format!("gradient at c0 output {i}"),
            &fc0[i].2,
            &bc0[i].2,
            TOL,
        );
    }
    let (fw, fb) = c0_grads_f64(&pair.cfg, &fc0);
    let (bw, bb) = c0_grads_f64(&pair.cfg, &bc0);
    cmp("c0.w fast vs f64", &get(&fast, "c0.w"), &fw, TOL);
    cmp("c0.b fast vs f64", &get(&fast, "c0.b"), &fb, TOL);
    cmp("c0.w burn vs f64", &get(&burn, "c0.w"), &bw, TOL);
    cmp("c0.b burn vs f64", &get(&burn, "c0.b"), &bb, TOL);
    // For the record only (see above): the amplified noise.
    let inf = f64::INFINITY;
    cmp(
        "c0.w fast vs burn",
        &get(&fast, "c0.w"),
        &get(&burn, "c0.w"),
        inf,
    );
    cmp(
        "c0.b fast vs burn",
        &get(&fast, "c0.b"),
        &get(&burn, "c0.b"),
        inf,
    );
    report.push(format!("split runs vs whole (largest) {split_worst:.1e}"));
    eprintln!("{}", report.join(", "));
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The fused frame loss against burn's `weighted_ce + sem_scal + geo_scal` on random logits
/// and labels with unknown (255) voxels and an absent class: the value and the gradient of
/// `0.7 * loss` (a scale other than 1 checks the upstream gradient is applied).
#[test]
fn fused_loss_matches_burn_losses() {
    let ad = Device::flex().autodiff();
    let mut rng = Rng(1818);
    // (classes, voxels, logit scale, absent class, share of unknown labels)
    let cases = [
        (20usize, 4099usize, 3.0f32, 7usize, 0.1f32),
        (20, 2048, 12.0, 13, 0.3),
        // Class 0 ("empty", geo_scal's reference class) absent.
        (5, 777, 2.0, 0, 0.05),
        (3, 301, 1.0, 2, 0.5),
    ];
    let mut bad = Vec::new();
    for &(c, l, scale, absent, unknown) in &cases {
        let z: Vec<f32> = (0..c * l).map(|_| scale * rng.sym()).collect();
        let labels: Vec<u8> = (0..l)
            .map(|_| {
                if rng.unit() < unknown {
                    255
                } else {
                    let mut y = rng.range(0, c - 1);
                    if y == absent {
                        y = (y + 1) % c;
                    }
                    y as u8
                }
            })
            .collect();
        assert!(labels.iter().all(|&y| y as usize != absent));
        // Weights as the trainer's (1 / ln count), 0 for the absent class.
        let mut counts = vec![0u64; c];
        for &y in &labels {
            if let Some(n) = counts.get_mut(y as usize) {
                *n += 1;
            }
        }
        let class_weight = class_weights(&counts, 1.0);
        let run = |fast: bool| {
            let zt = Tensor::<2>::from_data(TensorData::new(z.clone(), [c, l]), &ad).require_grad();
            let loss = if fast {
                loss_op::frame_loss(
                    zt.clone(),
                    Arc::new(LossTargets {
                        labels: labels.clone(),
                        class_weight: class_weight.clone(),
                    }),
                )
            } else {
                let t = Targets::new(&labels, &class_weight, &ad);
                weighted_ce(zt.clone(), &t) + sem_scal(zt.clone(), &t) + geo_scal(zt.clone(), &t)
            };
            let grads = loss.clone().mul_scalar(0.7).backward();
            (vals(loss), grad(&zt, &grads).unwrap())
        };
        let (fl, fg) = run(true);
        let (bl, bg) = run(false);
        let what = format!("{c} classes, {l} voxels, scale {scale}, class {absent} absent");
        let e = rel_l2(&fl, &bl);
        if e.is_nan() || e > TOL {
            bad.push(format!("{what}: loss {fl:?} vs {bl:?}, rel {e:.3e}"));
        }
        let e = rel_l2(&fg, &bg);
        if e.is_nan() || e > TOL {
            bad.push(format!("{what}: gradient rel L2 {e:.3e}"));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// 20 training steps on seq 00 with the fast ops and with burn's, same seed (same pairs,
/// augmentation and initialisation): the per-step losses agree within float noise.
///
/// Tolerance: relative difference <= 1e-4 at every step. The two op sets sum in different
/// orders, so a step's loss and gradients differ by ~1e-7 .. 1e-6 relative; AdamW amplifies
/// that over the steps (its update is ~ the sign of the gradient, whatever its size), and the
/// largest difference over the 20 steps was 9.8e-6 (step 19; printed by the test): 1e-4 leaves
/// a 10x margin. The bound was checked against deliberate errors in the fast ops (each
/// alone, the largest relative difference over the 20 steps): every conv's input gradient
/// x 1.05: 1.7e-3 (over 1e-4 from step 8); every weight gradient plus 5 % of its neighbour's
/// (`dw[i] += 0.05 dw[i+1]`): 9.1e-4 (from step 9); the fused loss's gradient x 1.05 on one
/// class's logits: 1.5e-4 (steps 18 and 20). A bound of 1e-3 would have caught only the
/// first. A constant factor on a whole gradient tensor (bias gradient x 1.05: 8.6e-6) cannot
/// show here at all, as AdamW's update does not depend on it: the op tests above catch it.
#[test]
fn twenty_steps_give_the_same_loss_curve_with_either_op_set() {
    let Some(root) = kitti_root() else { return };
    let run = |ops: OpSet| {
        let out = Tmp::new("fast-ops-test");
        let mut o = TrainOptions::new(root.clone(), out.path().to_path_buf(), 20);
        o.train = vec!["00".into()];
        o.val = vec![];
        o.val_every = 0;
        // Three pairs: at ~3 s per step with burn's ops on 2 cores, 20 steps stay ~1 minute.
        o.max_frames = Some(4);
        o.cache = cache();
        o.quiet = true;
        o.ops = ops;
        let t = std::time::Instant::now();
        let s = train(&o).unwrap();
        eprintln!(
            "ops {}: 20 steps in {:.1} s",
            ops.name(),
            t.elapsed().as_secs_f64()
        );
        s.losses.iter().map(|p| p.1).collect::<Vec<f64>>()
    };
    let fast = run(OpSet::Fast);
    let burn = run(OpSet::Burn);
    assert_eq!(fast.len(), 20);
    assert_eq!(burn.len(), 20);
    let rel: Vec<f64> = fast
        .iter()
        .zip(&burn)
        .map(|(a, b)| (a - b).abs() / b.abs())
        .collect();
    let worst = rel.iter().cloned().fold(0.0, f64::max);
    eprintln!("fast {fast:?}\nburn {burn:?}\nlargest relative difference {worst:.2e}");
    assert!(
        rel.iter().all(|&r| r <= 1e-4),
        "the loss curves differ: relative differences {rel:?}"
    );
}
