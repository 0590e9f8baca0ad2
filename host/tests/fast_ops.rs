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
mod common;
use common::Tmp;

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

/// One conv of the random comparison: `[1, cin, ..inp]` (2 or 3 spatial axes), cubic kernel
/// `k`, stride, padding and dilation on every axis.
#[derive(Clone, Debug)]
struct Case {
    cin: usize,
    cout: usize,
    inp: Vec<usize>,
    k: usize,
    spd: [usize; 3],
    relu: bool,
    /// Whether the input is a leaf that requires a gradient (the image into `c0` is not).
    x_grad: bool,
}

/// What one run of a conv gives: the output and the gradients of `sum(y * r)`.
struct ConvRun {
    y: Vec<f32>,
    dx: Option<Vec<f32>>,
    dw: Option<Vec<f32>>,
    db: Option<Vec<f32>>,
}

/// Runs `c` with the fast op (`fast`) or burn's conv + ReLU on the autodiff device, from the
/// given values, and backpropagates `sum(y * r)`.
fn run_case(c: &Case, x: &[f32], w: &[f32], b: &[f32], r: &[f32], fast: bool) -> ConvRun {
    let ad = Device::flex().autodiff();
    let n = c.inp.len();
    let mut xs = vec![1, c.cin];
    xs.extend(&c.inp);
    let mut ws = vec![c.cout, c.cin];
    ws.extend(std::iter::repeat_n(c.k, n));
    let [s, p, d] = c.spd;
    macro_rules! go {
        ($dim:literal, $burn:ident) => {{
            let mut xt = Tensor::<$dim>::from_data(TensorData::new(x.to_vec(), xs), &ad);
            if c.x_grad {
                xt = xt.require_grad();
            }
            let wt = Tensor::<$dim>::from_data(TensorData::new(w.to_vec(), ws), &ad).require_grad();
            let bt =
                Tensor::<1>::from_data(TensorData::new(b.to_vec(), [c.cout]), &ad).require_grad();
            let y = if fast {
                conv_op::conv(xt.clone(), wt.clone(), bt.clone(), c.spd, c.relu)
            } else {
                let y = $burn(
                    xt.clone(),
                    wt.clone(),
                    Some(bt.clone()),
                    ConvOptions::new([s; $dim - 2], [p; $dim - 2], [d; $dim - 2], 1),
                );
                if c.relu {
                    relu(y)
                } else {
                    y
                }
            };
            let dims = y.dims();
            let rt = Tensor::<$dim>::from_data(
                TensorData::new(r[..dims.iter().product()].to_vec(), dims),
                &ad,
            );
            let grads = (y.clone() * rt).sum().backward();
            ConvRun {
                y: vals(y),
                dx: grad(&xt, &grads),
                dw: grad(&wt, &grads),
                db: grad(&bt, &grads),
            }
        }};
    }
    match n {
        2 => go!(4, conv2d),
        3 => go!(5, conv3d),
        _ => unreachable!(),
    }
}

/// The fast op's forward on the plain flex device (no autodiff: what validation runs).
fn plain_forward(c: &Case, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let dev = Device::flex();
    let mut xs = vec![1, c.cin];
    xs.extend(&c.inp);
    let mut ws = vec![c.cout, c.cin];
    ws.extend(std::iter::repeat_n(c.k, c.inp.len()));
    let bt = Tensor::<1>::from_data(TensorData::new(b.to_vec(), [c.cout]), &dev);
    if c.inp.len() == 2 {
        let xt = Tensor::<4>::from_data(TensorData::new(x.to_vec(), xs), &dev);
        let wt = Tensor::<4>::from_data(TensorData::new(w.to_vec(), ws), &dev);
        vals(conv_op::conv(xt, wt, bt, c.spd, c.relu))
    } else {
        let xt = Tensor::<5>::from_data(TensorData::new(x.to_vec(), xs), &dev);
        let wt = Tensor::<5>::from_data(TensorData::new(w.to_vec(), ws), &dev);
        vals(conv_op::conv(xt, wt, bt, c.spd, c.relu))
    }
}

/// Checks one case; returns a description of each comparison over the tolerance, and whether
/// burn's output was all zero (every ReLU output cut: a case that checks little).
fn check_case(c: &Case, rng: &mut Rng) -> (Vec<String>, bool) {
    // The kernels must cover the case (else the op falls back to burn and the comparison
    // would be burn against itself).
    let n = c.inp.len();
    let geom = if n == 3 {
        ConvGeom::new(
            c.cin,
            c.cout,
            [c.inp[0], c.inp[1], c.inp[2]],
            [c.k; 3],
            [c.spd[0]; 3],
            [c.spd[1]; 3],
            [c.spd[2]; 3],
        )
    } else {
        ConvGeom::new(
            c.cin,
            c.cout,
            [1, c.inp[0], c.inp[1]],
            [1, c.k, c.k],
            [1, c.spd[0], c.spd[0]],
            [0, c.spd[1], c.spd[1]],
            [1, c.spd[2], c.spd[2]],
        )
    };
    let geom = geom.unwrap_or_else(|e| panic!("{c:?}: the kernels refuse it: {e:?}"));
    let x = rng.vec(c.cin * c.inp.iter().product::<usize>());
    let w = rng.vec(c.cout * c.cin * c.k.pow(n as u32));
    let b = rng.vec(c.cout);
    let r = rng.vec(c.cout * geom.out_len());
    let fast = run_case(c, &x, &w, &b, &r, true);
    let burn = run_case(c, &x, &w, &b, &r, false);
    let dead = burn.y.iter().all(|&v| v == 0.0);
    let mut bad = Vec::new();
    let mut cmp = |what: &str, a: &Option<Vec<f32>>, b: &Option<Vec<f32>>| match (a, b) {
        (Some(a), Some(b)) => {
            let e = rel_l2(a, b);
            if e.is_nan() || e > TOL {
                bad.push(format!("{c:?}: {what} rel L2 {e:.3e}"));
            }
        }
        (None, None) => {}
        _ => bad.push(format!(
            "{c:?}: {what} present in one run only (fast {}, burn {})",
            a.is_some(),
            b.is_some()
        )),
    };
    cmp("y", &Some(fast.y.clone()), &Some(burn.y.clone()));
    cmp(
        "y (plain flex)",
        &Some(plain_forward(c, &x, &w, &b)),
        &Some(burn.y),
    );
    cmp("dx", &fast.dx, &burn.dx);
    cmp("dw", &fast.dw, &burn.dw);
    cmp("db", &fast.db, &burn.db);
    assert_eq!(burn.dx.is_some(), c.x_grad, "{c:?}");
    assert!(burn.dw.is_some() && burn.db.is_some(), "{c:?}");
    (bad, dead)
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

/// Every parameter gradient of the network, by the core's layer names (`e1.w`, `e1.b`, ...,
/// `h1.init`, `h2.init`), `None` where the parameter got none.
fn param_grads(net: &SlcfNet, grads: &Gradients) -> Vec<(String, Option<Vec<f32>>)> {
    fn p<const D: usize>(t: &Param<Tensor<D>>, grads: &Gradients) -> Option<Vec<f32>> {
        grad(t, grads)
    }
    let mut out = Vec::new();
    let two: [(&str, &Conv2); 7] = [
        ("c0", &net.c0),
        ("c1", &net.c1),
        ("c2", &net.c2),
        ("c3", &net.c3),
        ("lat1", &net.lat1),
        ("lat2", &net.lat2),
        ("lat3", &net.lat3),
    ];
    for (name, c) in two {
        out.push((format!("{name}.w"), p(&c.weight, grads)));
        out.push((format!("{name}.b"), p(&c.bias, grads)));
    }
    let three: [(&str, &Conv3); 11] = [
        ("e1", &net.e1),
        ("d1", &net.d1),
        ("e2", &net.e2),
        ("d2", &net.d2),
        ("e3", &net.e3),
        ("u3", &net.u3),
        ("f2", &net.f2),
        ("u2", &net.u2),
        ("f1", &net.f1),
        ("hd", &net.hd),
        ("cls", &net.cls),
    ];
    for (name, c) in three {
        out.push((format!("{name}.w"), p(&c.weight, grads)));
        out.push((format!("{name}.b"), p(&c.bias, grads)));
    }
    out.push(("h1.init".into(), p(&net.h1_init, grads)));
    out.push(("h2.init".into(), p(&net.h2_init, grads)));
    out
}

/// Two real consecutive frames of seq 00 and what a training step on them needs.
struct RealPair {
    cfg: Config,
    frames: Vec<PreparedFrame>,
    class_weight: Vec<f32>,
    prior: Vec<f32>,
    warps: (Vec<u32>, Vec<u32>),
}

/// What one training step on a [`RealPair`] gives.
struct Step {
    /// Logits `[C, L1]` of both frames.
    logits: [Vec<f32>; 2],
    /// The step loss (mean of the two frame losses).
    loss: Vec<f32>,
    /// Every parameter gradient ([`param_grads`]).
    params: Vec<(String, Option<Vec<f32>>)>,
}

impl RealPair {
    fn load(root: &Path) -> RealPair {
        let cfg = TrainOptions::new(root.to_path_buf(), PathBuf::new(), 1).config();
        let ds = open_dataset(root).unwrap();
        let frames = load_sequence(&cfg, &ds, "00", Some(2), &cache()).unwrap();
        assert_eq!(frames.len(), 2);
        // Class weights and the classifier's prior bias as `train` computes them.
        let mut counts = vec![0u64; cfg.classes as usize];
        for f in &frames {
            for &y in &f.labels_l1 {
                if let Some(c) = counts.get_mut(y as usize) {
                    *c += 1;
                }
            }
        }
        let total: u64 = counts.iter().sum::<u64>().max(1);
        let prior = counts
            .iter()
            .map(|&n| ((n.max(1) as f64) / total as f64).ln() as f32)
            .collect();
        let warps = warp_maps(&cfg, &frames[0], &frames[1]);
        RealPair {
            cfg,
            class_weight: class_weights(&counts, 1.0),
            prior,
            frames,
            warps,
        }
    }

    /// The network of every run: the same seeded initialisation and prior bias.
    fn net(&self, ad: &Device, ops: OpSet) -> SlcfNet {
        SlcfNet::new_seeded(&self.cfg, ad, 5)
            .with_cls_bias(&self.prior, ad)
            .with_ops(ops)
    }

    /// The input tensors of both frames (the second with the warp from the first).
    fn tensors(&self, ad: &Device) -> [FrameTensors; 2] {
        let (w1, w2) = &self.warps;
        [
            frame_tensors(&self.cfg, &self.frames[0], &Augment::NONE, None, ad),
            frame_tensors(
                &self.cfg,
                &self.frames[1],
                &Augment::NONE,
                Some((w1, w2)),
                ad,
            ),
        ]
    }

    /// The step loss of the two frames' logits, as `train` computes it.
    fn loss(&self, ops: OpSet, logits: [&Tensor<2>; 2], ad: &Device) -> Tensor<1> {
        let l = |i: usize| {
            let t = logits[i].clone();
            frame_loss(ops, t, &self.frames[i].labels_l1, &self.class_weight, ad)
        };
        (l(0) + l(1)).div_scalar(2.0)
    }

    /// One step with `ops`: frame 0 from the learned initial state, frame 1 from its warped
    /// state, the loss of both, backpropagated.
    fn step(&self, ops: OpSet) -> Step {
        let ad = Device::flex().autodiff();
        let net = self.net(&ad, ops);
        let [ta, tb] = self.tensors(&ad);
        let oa = net.forward(&self.cfg, &ta, None);
        let ob = net.forward(&self.cfg, &tb, Some((oa.h1.clone(), oa.h2.clone())));
        let (la, lb) = (flat(&oa.logits), flat(&ob.logits));
        let loss = self.loss(ops, [&la, &lb], &ad);
        let grads = loss.backward();
        Step {
            logits: [vals(la), vals(lb)],
            loss: vals(loss),
            params: param_grads(&net, &grads),
        }
    }

    /// [`Self::step`] with burn's ops, c0's outputs detached into leaves so that the loss's
    /// gradient with respect to them can be read (the network itself has no such hook: the
    /// rest of the forward is [`forward_after_c0`]). Returns the step (c0 gets no gradient)
    /// and, per frame, c0's input image, its output and the gradient of the loss with respect
    /// to that output.
    #[allow(clippy::type_complexity)]
    fn step_from_c0(&self, ops: OpSet) -> (Step, [(Vec<f32>, Vec<f32>, Vec<f32>); 2]) {
        let ad = Device::flex().autodiff();
        let net = self.net(&ad, ops);
        let [ta, tb] = self.tensors(&ad);
        let leaf = |t: &FrameTensors| {
            let y = net.c0.forward(t.image.clone());
            let v = vals(y.clone());
            (y.detach().require_grad(), v)
        };
        let ((xa, ya), (xb, yb)) = (leaf(&ta), leaf(&tb));
        let oa = forward_after_c0(&net, &self.cfg, &ta, None, xa.clone());
        let ob = forward_after_c0(
            &net,
            &self.cfg,
            &tb,
            Some((oa.h1.clone(), oa.h2.clone())),
            xb.clone(),
        );
        let (la, lb) = (flat(&oa.logits), flat(&ob.logits));
        let loss = self.loss(ops, [&la, &lb], &ad);
        let grads = loss.backward();
        let c0 = [
            (vals(ta.image.clone()), ya, grad(&xa, &grads).unwrap()),
            (vals(tb.image.clone()), yb, grad(&xb, &grads).unwrap()),
        ];
        let step = Step {
            logits: [vals(la), vals(lb)],
            loss: vals(loss),
            params: param_grads(&net, &grads),
        };
        (step, c0)
    }
}

/// Logits `[1, C, X, Y, Z]` as `[C, X Y Z]`.
fn flat(t: &Tensor<5>) -> Tensor<2> {
    let [_, c, x, y, z] = t.dims();
    t.clone().reshape([c, x * y * z])
}

/// `SlcfNet::forward` from c0's output `x0` on (a copy of `net.rs`'s forward without the
/// fake quantization; [`slcf_s_with_fast_ops_matches_burn_on_real_frames`] checks that it
/// gives the same loss and gradients as the network's own forward).
fn forward_after_c0(
    net: &SlcfNet,
    cfg: &Config,
    f: &FrameTensors,
    prev: Option<(Tensor<5>, Tensor<5>)>,
    x0: Tensor<4>,
) -> FrameOutput {
    let (g1, g2) = (cfg.grid(0), cfg.grid(1));
    let x1 = net.c1.forward(x0);
    let x2 = net.c2.forward(x1.clone());
    let x3 = net.c3.forward(x2.clone());
    let lats = [
        net.lat1.forward(x1),
        net.lat2.forward(x2),
        net.lat3.forward(x3),
    ];
    let mut g: Option<Tensor<2>> = None;
    for (lat, idx) in lats.into_iter().zip(f.lat_index.iter()) {
        let [_, c, h, w] = lat.dims();
        let v = lat.reshape([c, h * w]).select(1, idx.clone());
        g = Some(match g {
            None => v,
            Some(acc) => acc + v,
        });
    }
    let lat = cfg.lat as usize;
    let g = g
        .unwrap()
        .mul(f.gdp_weight.clone())
        .reshape([1, lat, g1.x, g1.y, g1.z]);
    let e1 = net.e1.forward(g);
    let d1 = net.d1.forward(e1.clone());
    let e2 = net.e2.forward(d1);
    let d2 = net.d2.forward(e2.clone());
    let e3 = net.e3.forward(d2);
    let u3 = net.u3.forward(e3);
    let s2 = up2(u3) + e2;
    let initial = |p: &Param<Tensor<2>>, d: [usize; 3]| {
        let v = p.val();
        let [c, n] = v.dims();
        if n == 1 {
            v.reshape([1, c, 1, 1, 1]).expand([1, c, d[0], d[1], d[2]])
        } else {
            v.reshape([1, c, d[0], d[1], d[2]])
        }
    };
    let warp = |h: Tensor<5>, (idx, mask): &(Tensor<1, Int>, Tensor<2>)| {
        let [n, c, a, b, d] = h.dims();
        h.reshape([c, a * b * d])
            .select(1, idx.clone())
            .mul(mask.clone())
            .reshape([n, c, a, b, d])
    };
    let (h1p, h2p) = match (prev, &f.warp1, &f.warp2) {
        (Some((h1, h2)), Some(m1), Some(m2)) => (warp(h1, m1), warp(h2, m2)),
        _ => (
            initial(&net.h1_init, [g1.x, g1.y, g1.z]),
            initial(&net.h2_init, [g2.x, g2.y, g2.z]),
        ),
    };
    let h2 = net.f2.forward(Tensor::cat(vec![s2, h2p], 1));
    let u2 = net.u2.forward(h2.clone());
    let s1 = up2(u2) + e1;
    let h1 = net.f1.forward(Tensor::cat(vec![s1, h1p], 1));
    let hd = net.hd.forward(h1.clone());
    let logits = net.cls.forward(hd);
    FrameOutput {
        logits,
        h1,
        h2,
        aux: Vec::new(),
    }
}

/// c0's weight and bias gradients, summed in f64 over the frames: for each frame, its input
/// image `[3, H, W]`, its output (for the ReLU mask) and the loss's gradient with respect to
/// that output.
fn c0_grads_f64(cfg: &Config, frames: &[(Vec<f32>, Vec<f32>, Vec<f32>)]) -> (Vec<f32>, Vec<f32>) {
    let spec = cfg.conv(LayerId::C0);
    let (ci_n, co_n, k) = (spec.cin, spec.cout, spec.k);
    let (s, p, d) = (spec.stride, spec.pad, spec.dil);
    let img = cfg.image();
    let (h, w) = (img.h, img.w);
    let out = |n: usize| (n + 2 * p - d * (k - 1) - 1) / s + 1;
    let (oh, ow) = (out(h), out(w));
    let mut dw = vec![0f64; co_n * ci_n * k * k];
    let mut db = vec![0f64; co_n];
    for (x, y, dy) in frames {
        assert_eq!(x.len(), ci_n * h * w);
        assert_eq!(dy.len(), co_n * oh * ow);
        for co in 0..co_n {
            let g: Vec<f64> = (co * oh * ow..(co + 1) * oh * ow)
                .map(|i| if y[i] > 0.0 { f64::from(dy[i]) } else { 0.0 })
                .collect();
            db[co] += g.iter().sum::<f64>();
            for ci in 0..ci_n {
                let xc = &x[ci * h * w..(ci + 1) * h * w];
                for ky in 0..k {
                    for kx in 0..k {
                        let mut acc = 0f64;
                        for oy in 0..oh {
                            let Some(iy) = (oy * s + ky * d).checked_sub(p).filter(|&v| v < h)
                            else {
                                continue;
                            };
                            for ox in 0..ow {
                                let Some(ix) = (ox * s + kx * d).checked_sub(p).filter(|&v| v < w)
                                else {
                                    continue;
                                };
                                acc += g[oy * ow + ox] * f64::from(xc[iy * w + ix]);
                            }
                        }
                        dw[((co * ci_n + ci) * k + ky) * k + kx] += acc;
                    }
                }
            }
        }
    }
    let f = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
    (f(dw), f(db))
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
