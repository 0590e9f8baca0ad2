//! Study: does the burn forward with the int8 engine's rounding simulated (`FakeQuant`, the
//! forward that quantization-aware training uses) disagree with the float forward as the int8
//! engine does? Runs a validation sequence through the float forward and the fake-quantized one
//! (each carrying its own state) and prints their label agreement per frame on the 1:1 grid:
//! all voxels, the camera FoV, and the FoV voxels the float forward calls occupied (the
//! figures `slcf eval` reports for the int8 engine). With `--only A,B` only those activations
//! are quantized, with `--without A,B` all but those; `--no-weights` leaves the weights in
//! float; `--each` repeats the run with one activation at a time.
//!
//! ```sh
//! cargo run --release -p slcf-tests --features train --example fake_quant -- \
//!     models/slcf-s.f32.slcf models/slcf-s.int8.slcf ../shared/kitti-mini 09 [--each]
//! ```

use std::path::PathBuf;

use slcf_core::model::quant::{ActId, ACTS};
use slcf_host::train::export::load_slcf;
use slcf_host::train::fake_quant::{Agreement, FakeQuant};
use slcf_host::train::frame::PreparedFrame;
use slcf_host::train::prepare::{load_sequence, open_dataset};
use slcf_host::train::run::{argmax_labels, run_sequence_q, to_full};
use slcf_host::train::{Device, SlcfNet};

type Error = Box<dyn std::error::Error>;

fn labels(
    net: &SlcfNet,
    cfg: &slcf_core::config::Config,
    frames: &[PreparedFrame],
    dev: &Device,
    q: Option<&FakeQuant>,
) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    run_sequence_q(net, cfg, frames, dev, q, |_, logits| {
        out.push(to_full(cfg, &argmax_labels(logits)));
    });
    out
}

fn parse_ids(list: &str) -> Result<Vec<ActId>, Error> {
    list.split(',')
        .map(|n| {
            ACTS.iter()
                .copied()
                .find(|a| a.name() == n)
                .ok_or_else(|| format!("unknown activation {n:?}").into())
        })
        .collect()
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let flag = |f: &str| {
        args.iter()
            .position(|a| a == f)
            .and_then(|i| args.get(i + 1))
    };
    let model = PathBuf::from(pos.first().map_or("models/slcf-s.f32.slcf", |s| s.as_str()));
    let int8 = PathBuf::from(pos.get(1).map_or("models/slcf-s.int8.slcf", |s| s.as_str()));
    let root = PathBuf::from(pos.get(2).map_or("../shared/kitti-mini", |s| s.as_str()));
    let seq = pos.get(3).map_or("09", |s| s.as_str()).to_string();
    let dev = Device::flex();
    let (net, cfg) = load_slcf(&model, &dev)?;
    let mut fq = FakeQuant::from_int8_file(&int8, &cfg)?;
    fq.weights = !args.iter().any(|a| a == "--no-weights");
    if let Some(l) = flag("--only") {
        let ids = parse_ids(l)?;
        for a in ACTS {
            fq.enabled[a.index()] = ids.contains(&a);
        }
    }
    if let Some(l) = flag("--without") {
        for a in parse_ids(l)? {
            fq.enabled[a.index()] = false;
        }
    }
    let ds = open_dataset(&root)?;
    let frames = load_sequence(&cfg, &ds, &seq, None, &PathBuf::from("target/slcf-cache"))?;
    let float = labels(&net, &cfg, &frames, &dev, None);
    let report = |name: &str, q: &FakeQuant, per_frame: bool| {
        let ql = labels(&net, &cfg, &frames, &dev, Some(q));
        let mut all = Agreement::default();
        for (i, f) in frames.iter().enumerate() {
            let mut one = Agreement::default();
            one.add(&float[i], &ql[i], &f.fov_full);
            all.add(&float[i], &ql[i], &f.fov_full);
            if per_frame {
                let p = one.percent();
                println!(
                    "  frame {:>6}: all {:.2} FoV {:.2} occupied FoV {:.2}",
                    f.frame, p[0], p[1], p[2]
                );
            }
        }
        let p = all.percent();
        println!(
            "{name}: all {:.2} % | FoV {:.2} % | occupied in float, FoV {:.2} %",
            p[0], p[1], p[2]
        );
    };
    report("fake-quant vs float", &fq, true);
    if args.iter().any(|a| a == "--each") {
        let mut w = fq.clone();
        w.enabled = vec![false; ACTS.len()];
        report("weights only", &w, false);
        for a in ACTS {
            if a == ActId::Img || a == ActId::Logits {
                continue;
            }
            let mut one = fq.clone();
            one.weights = false;
            one.enabled = vec![false; ACTS.len()];
            one.enabled[a.index()] = true;
            report(&format!("only {}", a.name()), &one, false);
        }
    }
    Ok(())
}
