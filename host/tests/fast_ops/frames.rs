//! The real-frame comparison's helpers: every parameter gradient by name, a pair of real
//! frames through either op set, and c0's gradient in f64.

use super::*;

/// Every parameter gradient of the network, by the core's layer names (`e1.w`, `e1.b`, ...,
/// `h1.init`, `h2.init`), `None` where the parameter got none.
pub(super) fn param_grads(net: &SlcfNet, grads: &Gradients) -> Vec<(String, Option<Vec<f32>>)> {
    pub(super) fn p<const D: usize>(t: &Param<Tensor<D>>, grads: &Gradients) -> Option<Vec<f32>> {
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
pub(super) struct RealPair {
    pub(super) cfg: Config,
    pub(super) frames: Vec<PreparedFrame>,
    pub(super) class_weight: Vec<f32>,
    pub(super) prior: Vec<f32>,
    pub(super) warps: (Vec<u32>, Vec<u32>),
}

/// What one training step on a [`RealPair`] gives.
pub(super) struct Step {
    /// Logits `[C, L1]` of both frames.
    pub(super) logits: [Vec<f32>; 2],
    /// The step loss (mean of the two frame losses).
    pub(super) loss: Vec<f32>,
    /// Every parameter gradient ([`param_grads`]).
    pub(super) params: Vec<(String, Option<Vec<f32>>)>,
}

impl RealPair {
    pub(super) fn load(root: &Path) -> RealPair {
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
    pub(super) fn net(&self, ad: &Device, ops: OpSet) -> SlcfNet {
        SlcfNet::new_seeded(&self.cfg, ad, 5)
            .with_cls_bias(&self.prior, ad)
            .with_ops(ops)
    }

    /// The input tensors of both frames (the second with the warp from the first).
    pub(super) fn tensors(&self, ad: &Device) -> [FrameTensors; 2] {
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
    pub(super) fn loss(&self, ops: OpSet, logits: [&Tensor<2>; 2], ad: &Device) -> Tensor<1> {
        let l = |i: usize| {
            let t = logits[i].clone();
            frame_loss(ops, t, &self.frames[i].labels_l1, &self.class_weight, ad)
        };
        (l(0) + l(1)).div_scalar(2.0)
    }

    /// One step with `ops`: frame 0 from the learned initial state, frame 1 from its warped
    /// state, the loss of both, backpropagated.
    pub(super) fn step(&self, ops: OpSet) -> Step {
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
    pub(super) fn step_from_c0(&self, ops: OpSet) -> (Step, [(Vec<f32>, Vec<f32>, Vec<f32>); 2]) {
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
pub(super) fn flat(t: &Tensor<5>) -> Tensor<2> {
    let [_, c, x, y, z] = t.dims();
    t.clone().reshape([c, x * y * z])
}

/// `SlcfNet::forward` from c0's output `x0` on (a copy of `net.rs`'s forward without the
/// fake quantization; [`slcf_s_with_fast_ops_matches_burn_on_real_frames`] checks that it
/// gives the same loss and gradients as the network's own forward).
pub(super) fn forward_after_c0(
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
    let g = SlcfNet::gdp_burn(cfg, lats, f);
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
pub(super) fn c0_grads_f64(
    cfg: &Config,
    frames: &[(Vec<f32>, Vec<f32>, Vec<f32>)],
) -> (Vec<f32>, Vec<f32>) {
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
