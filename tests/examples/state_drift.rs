//! Study: does the recurrent state drift over a sequence? The network is trained on pairs of
//! frames (t-1 from the learned initial state, t from its warped state), but the validation
//! pass and the engine carry the state over the whole sequence. This runs the burn float
//! forward over a validation sequence twice — state carried (as `slcf train`'s validation and
//! `slcf eval`), and "pairs" (every frame t > 0 run after t-1 started from the initial state,
//! the training regime) — and prints FoV IoU / mIoU per frame and in all, next to the
//! single-scan occupancy baseline of the same frame.
//!
//! ```sh
//! cargo run --release -p slcf-tests --features train --example state_drift -- \
//!     models/slcf-s.f32.slcf ../shared/kitti-mini 09
//! ```

use std::path::PathBuf;

use slcf_host::train::eval::EvalAcc;
use slcf_host::train::export::load_slcf;
use slcf_host::train::prepare::{load_sequence, open_dataset};
use slcf_host::train::validate::{argmax_labels, run_sequence, to_full};
use slcf_host::train::Device;

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let model = PathBuf::from(args.first().map_or("models/slcf-s.f32.slcf", |s| s));
    let root = PathBuf::from(args.get(1).map_or("../shared/kitti-mini", |s| s));
    let seq = args.get(2).map_or("09", |s| s).to_string();
    let device = Device::flex();
    let (net, cfg) = load_slcf(&model, &device)?;
    let ds = open_dataset(&root)?;
    let frames = load_sequence(&cfg, &ds, &seq, None, &PathBuf::from("target/slcf-cache"))?;
    let mut carried = Vec::new();
    run_sequence(&net, &cfg, &frames, &device, |_, logits| {
        carried.push(to_full(&cfg, &argmax_labels(logits)));
    });
    let mut pairs = vec![carried[0].clone()];
    for i in 1..frames.len() {
        run_sequence(&net, &cfg, &frames[i - 1..=i], &device, |j, logits| {
            if j == 1 {
                pairs.push(to_full(&cfg, &argmax_labels(logits)));
            }
        });
    }
    /// `IoU mIoU P R` of one score, in percent.
    fn cells(s: &slcf_host::train::eval::Scores) -> String {
        format!(
            "{:.2} {:.2} {:.1} {:.1}",
            100.0 * s.iou,
            100.0 * s.miou,
            100.0 * s.precision,
            100.0 * s.recall
        )
    }
    let mut all = [EvalAcc::default(), EvalAcc::default(), EvalAcc::default()];
    println!("frame | carried IoU mIoU P R | pairs IoU mIoU P R | single-scan IoU");
    for (i, f) in frames.iter().enumerate() {
        let preds = [&carried[i], &pairs[i], &f.scan_occ];
        let mut one = [EvalAcc::default(), EvalAcc::default(), EvalAcc::default()];
        for ((a, o), p) in all.iter_mut().zip(one.iter_mut()).zip(preds) {
            a.add(p, &f.labels_full, &f.fov_full)?;
            o.add(p, &f.labels_full, &f.fov_full)?;
        }
        let [c, p, s] = one.map(|a| a.scores().0);
        println!(
            "{:06} | {} | {} | {:.2}",
            f.frame,
            cells(&c),
            cells(&p),
            100.0 * s.iou
        );
    }
    let [c, p, s] = all.map(|a| a.scores().0);
    println!(
        "all    | {} | {} | {:.2}",
        cells(&c),
        cells(&p),
        100.0 * s.iou
    );
    Ok(())
}
