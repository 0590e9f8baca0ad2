//! Study: the empty/occupied decision threshold, scored the way the validation scores it.
//! `slcf train --calibrate-empty` fits one offset `b` added to the empty logit on the
//! training frames' known L1 voxels; the validation pass scores 1:1 voxels (predictions
//! upsampled x2) in the camera FoV and on the full grid. This runs a model recurrently over
//! sequences and prints, per offset, the completion IoU at 1:1 in the FoV on the training
//! sequences and on the validation sequence, so that the offset can be fitted on training data
//! with the reported metric.
//!
//! ```sh
//! cargo run --release -p slcf-tests --features train --example empty_bias -- \
//!     MODEL ../shared/kitti-mini 00,02,03,05,07 09
//! ```

use std::path::PathBuf;

use slcf_host::train::export::load_slcf;
use slcf_host::train::net::tensor_vec;
use slcf_host::train::prepare::{load_sequence, open_dataset};
use slcf_host::train::validate::run_sequence;
use slcf_host::train::Device;

type Error = Box<dyn std::error::Error>;

/// Margin bins: `(max_{c>0} logit - logit_0)` in steps of 1/8 over -16..16.
const BINS: usize = 256;
fn bin(m: f32) -> usize {
    ((m + 16.0) * 8.0).clamp(0.0, (BINS - 1) as f32) as usize
}
fn offset(b: usize) -> f32 {
    b as f32 / 8.0 - 16.0
}

/// 1:1 FoV voxel counts per margin bin of their L1 parent: (occupied in GT, empty in GT).
fn histogram(
    model: &std::path::Path,
    root: &std::path::Path,
    seqs: &[&str],
) -> Result<(Vec<u64>, Vec<u64>), Error> {
    let device = Device::flex();
    let (net, cfg) = load_slcf(model, &device)?;
    let ds = open_dataset(root)?;
    let (mut occ, mut emp) = (vec![0u64; BINS], vec![0u64; BINS]);
    let g = cfg.grid(0);
    let s = cfg.grid_scale(0);
    for name in seqs {
        let frames = load_sequence(&cfg, &ds, name, None, &PathBuf::from("target/slcf-cache"))?;
        run_sequence(&net, &cfg, &frames, &device, |i, logits| {
            let [_, c, x, y, z] = logits.dims();
            let l = x * y * z;
            let v = tensor_vec(logits.to_data());
            let margin: Vec<f32> = (0..l)
                .map(|vox| {
                    let best = (1..c)
                        .map(|k| v[k * l + vox])
                        .fold(f32::NEG_INFINITY, f32::max);
                    best - v[vox]
                })
                .collect();
            let f = &frames[i];
            for fx in 0..256 {
                for fy in 0..256 {
                    for fz in 0..32 {
                        let idx = (fx * 256 + fy) * 32 + fz;
                        if f.fov_full.get(idx).copied().unwrap_or(0) == 0 {
                            continue;
                        }
                        let gt = f.labels_full.get(idx).copied().unwrap_or(255);
                        if gt == 255 {
                            continue;
                        }
                        let p = ((fx / s) * g.y + fy / s) * g.z + fz / s;
                        let b = bin(margin.get(p).copied().unwrap_or(-16.0));
                        if gt != 0 {
                            occ[b] += 1;
                        } else {
                            emp[b] += 1;
                        }
                    }
                }
            }
        });
    }
    Ok((occ, emp))
}

/// Completion IoU when voxels with margin bin above `b` are occupied.
fn iou(occ: &[u64], emp: &[u64], b: usize) -> f64 {
    let tp: u64 = occ[b + 1..].iter().sum();
    let fp: u64 = emp[b + 1..].iter().sum();
    let fneg: u64 = occ[..=b].iter().sum();
    tp as f64 / (tp + fp + fneg).max(1) as f64
}

fn main() -> Result<(), Error> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let model = PathBuf::from(a.first().map_or("models/slcf-s.f32.slcf", |s| s));
    let root = PathBuf::from(a.get(1).map_or("../shared/kitti-mini", |s| s));
    let train: Vec<&str> = a
        .get(2)
        .map_or("00,02,03,05,07", |s| s)
        .split(',')
        .collect();
    let val: Vec<&str> = a.get(3).map_or("09", |s| s).split(',').collect();
    let (to, te) = histogram(&model, &root, &train)?;
    let (vo, ve) = histogram(&model, &root, &val)?;
    let zero = bin(0.0);
    let best = (0..BINS - 1)
        .max_by(|&x, &y| iou(&to, &te, x).total_cmp(&iou(&to, &te, y)))
        .unwrap_or(zero);
    println!("offset  train FoV IoU  val FoV IoU");
    for b in (0..BINS - 1).step_by(4) {
        let mark = if b == best || b == zero { " *" } else { "" };
        println!(
            "{:+6.2}  {:6.2}  {:6.2}{mark}",
            offset(b),
            100.0 * iou(&to, &te, b),
            100.0 * iou(&vo, &ve, b)
        );
    }
    println!(
        "no offset: train {:.2} val {:.2}; fitted on train at 1:1 FoV: {:+.3} -> train {:.2} val {:.2}",
        100.0 * iou(&to, &te, zero),
        100.0 * iou(&vo, &ve, zero),
        offset(best),
        100.0 * iou(&to, &te, best),
        100.0 * iou(&vo, &ve, best)
    );
    Ok(())
}
