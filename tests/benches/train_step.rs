//! One training step on real frames with both op sets: the fast ops (`slcf train`'s
//! default) and burn's own (`--ops burn`), side by side in one run so that their ratio is
//! measured under the same machine load. A step is what `slcf train` runs per step: the pair
//! (frames 0, 1 of sequence 00) forward, the loss of both frames, backward through both, one
//! AdamW update. Quote criterion's medians and their ratio, with the CPU model.
//!
//! `cargo bench -p slcf-tests --features train --bench train_step`. Needs ../shared/kitti-mini
//! (or `SLCF_KITTI_ROOT`).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use burn::optim::{AdamWConfig, GradientsParams};
use criterion::Criterion;
use slcf_host::train::fast::OpSet;
use slcf_host::train::frame::Augment;
use slcf_host::train::loss::class_weights;
use slcf_host::train::prepare::load_sequences;
use slcf_host::train::step::pair_loss;
use slcf_host::train::{Device, SlcfNet, TrainOptions};

fn main() {
    let Some(root) = slcf_tests::kitti_root() else {
        eprintln!("skipping: ../shared/kitti-mini not found (set SLCF_KITTI_ROOT)");
        return;
    };
    let cache = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/slcf-cache");
    let mut o = TrainOptions::new(root, std::env::temp_dir().join("slcf-bench-train"), 1);
    o.train = vec!["00".into()];
    o.max_frames = Some(2);
    o.cache = cache;
    let cfg = o.config();
    let prepared = load_sequences(&o, &cfg).expect("frames of sequence 00");
    let seq = &prepared.train[0];
    let mut counts = vec![0u64; cfg.classes as usize];
    for &y in seq.iter().flat_map(|f| f.labels_l1.iter()) {
        if let Some(c) = counts.get_mut(y as usize) {
            *c += 1;
        }
    }
    let cw = class_weights(&counts, 1.0);
    // As `slcf train` does (both op sets benefit alike).
    slcf_host::train::fast::tune_allocator();
    let ad = Device::flex().autodiff();
    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(20));
    for ops in [OpSet::Fast, OpSet::Burn] {
        let mut net = Some(SlcfNet::new_seeded(&cfg, &ad, 1).with_ops(ops));
        let mut optim = AdamWConfig::new().init();
        g.bench_function(ops.name(), |b| {
            b.iter(|| {
                let n = net.take().unwrap();
                let l = pair_loss(&n, &cfg, (&seq[0], &seq[1]), &Augment::NONE, None, &cw, &ad);
                let grads = GradientsParams::from_grads(l.loss.backward(), &n);
                net = Some(optim.step(1e-5, n, grads));
            })
        });
    }
    g.finish();
    c.final_summary();
}
