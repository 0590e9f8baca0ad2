//! Where one training step's time goes, for each op set: frame tensors, forward of the pair,
//! loss, backward, AdamW update (milliseconds, median of `--reps` steps, default 5) on frames
//! 0 and 1 of sequence 00. Flex runs eagerly, so wall time per phase is the phase's cost.
//!
//! `cargo run --release -p slcf-tests --features train --example train_phases [-- --reps N]
//! [--only fast|burn]]`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use burn::optim::{AdamWConfig, GradientsParams};
use slcf_host::train::fast::OpSet;
use slcf_host::train::frame::{frame_tensors, Augment};
use slcf_host::train::loss::class_weights;
use slcf_host::train::prepare::{load_sequences, warp_maps};
use slcf_host::train::step::frame_loss;
use slcf_host::train::{Device, SlcfNet, TrainOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let reps: usize = std::env::args()
        .skip_while(|a| a != "--reps")
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let only: Option<String> = std::env::args().skip_while(|a| a != "--only").nth(1);
    let root = slcf_tests::kitti_root().expect("../shared/kitti-mini (or SLCF_KITTI_ROOT)");
    let mut o = TrainOptions::new(root, std::env::temp_dir().join("slcf-phases"), 1);
    o.train = vec!["00".into()];
    o.max_frames = Some(2);
    o.cache = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/slcf-cache");
    let cfg = o.config();
    let p = load_sequences(&o, &cfg).expect("frames");
    let (fa, fb) = (&p.train[0][0], &p.train[0][1]);
    let mut counts = vec![0u64; cfg.classes as usize];
    for &y in fa.labels_l1.iter().chain(&fb.labels_l1) {
        if let Some(c) = counts.get_mut(y as usize) {
            *c += 1;
        }
    }
    let cw = class_weights(&counts, 1.0);
    // As `slcf train` does (both op sets benefit alike).
    slcf_host::train::fast::tune_allocator();
    let ad = Device::flex().autodiff();
    println!(
        "{:<5} {:>8} {:>8} {:>8} {:>9} {:>7} {:>8}",
        "ops", "inputs", "forward", "loss", "backward", "adamw", "step"
    );
    for ops in [OpSet::Fast, OpSet::Burn] {
        if only.as_deref().is_some_and(|o| o != ops.name()) {
            continue;
        }
        let mut net = SlcfNet::new_seeded(&cfg, &ad, 1).with_ops(ops);
        let mut optim = AdamWConfig::new().init();
        let mut t = vec![Vec::new(); 6];
        for _ in 0..reps + 1 {
            let t0 = Instant::now();
            let (w1, w2) = warp_maps(&cfg, fa, fb);
            let ta = frame_tensors(&cfg, fa, &Augment::NONE, None, &ad);
            let tb = frame_tensors(&cfg, fb, &Augment::NONE, Some((&w1, &w2)), &ad);
            let t1 = Instant::now();
            let oa = net.forward(&cfg, &ta, None);
            let ob = net.forward(&cfg, &tb, Some((oa.h1.clone(), oa.h2.clone())));
            let t2 = Instant::now();
            let l2 = |x: &burn::tensor::Tensor<5>| {
                let [_, c, a, b, d] = x.dims();
                x.clone().reshape([c, a * b * d])
            };
            let loss = (frame_loss(ops, l2(&oa.logits), &fa.labels_l1, &cw, &ad)
                + frame_loss(ops, l2(&ob.logits), &fb.labels_l1, &cw, &ad))
            .div_scalar(2.0);
            let _ = loss.clone().into_data();
            let t3 = Instant::now();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            let t4 = Instant::now();
            net = optim.step(1e-5, net, grads);
            let t5 = Instant::now();
            for (v, (a, b)) in
                t.iter_mut()
                    .zip([(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t0, t5)])
            {
                v.push((b - a).as_secs_f64() * 1e3);
            }
        }
        let m: Vec<f64> = t.into_iter().map(|v| median(v[1..].to_vec())).collect();
        println!(
            "{:<5} {:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>7.1} {:>8.1}",
            ops.name(),
            m[0],
            m[1],
            m[2],
            m[3],
            m[4],
            m[5]
        );
    }
}
