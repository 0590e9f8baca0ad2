//! Study: does the burn forward with the int8 engine's rounding simulated (`FakeQuant`, the
//! forward that quantization-aware training uses) disagree with the float forward as the int8
//! engine does? Runs a validation sequence through the float forward and the fake-quantized one
//! (each carrying its own state) and prints their label agreement per frame on the 1:1 grid:
//! all voxels, the camera FoV, and the FoV voxels the float forward calls occupied (the
//! figures `slcf eval` reports for the int8 engine). With `--only A,B` only those activations
//! are quantized, with `--without A,B` all but those; `--no-weights` leaves the weights in
//! float; `--each` repeats the run with one activation at a time. `--noise` asks how much logit
//! error the occupied-voxel agreement can stand at all: it prints the fake-quant forward's
//! logit error on the FoV voxels the float forward calls occupied, the share of them whose
//! float top-2 margin is small, and the agreement the float labels keep when i.i.d. Gaussian
//! noise of a given standard deviation is added to every float logit. `--act-bits N` simulates
//! N-bit activation steps over the same ranges (how many bits the activations would need).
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
use slcf_host::train::validate::{argmax_labels, run_sequence_q, to_full};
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

/// Each frame's logits, flat `[c][x][y][z]` (L1).
fn logits(
    net: &SlcfNet,
    cfg: &slcf_core::config::Config,
    frames: &[PreparedFrame],
    dev: &Device,
    q: Option<&FakeQuant>,
) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    run_sequence_q(net, cfg, frames, dev, q, |_, l| {
        out.push(slcf_host::train::net::tensor_vec(l.clone().into_data()));
    });
    out
}

/// Argmax over the `c` classes of voxel `v` of flat `[c][voxels]` logits, each plus `noise(k)`.
fn top(l: &[f32], c: usize, v: usize, mut noise: impl FnMut(usize) -> f32) -> (usize, f32, f32) {
    let n = l.len() / c;
    let (mut best, mut b1, mut b2) = (0, f32::NEG_INFINITY, f32::NEG_INFINITY);
    for k in 0..c {
        let x = l[k * n + v] + noise(k);
        if x > b1 {
            (best, b2, b1) = (k, b1, x);
        } else if x > b2 {
            b2 = x;
        }
    }
    (best, b1, b2)
}

/// The `--noise` study (see the module doc), on the 1:1 grid as `slcf eval` counts it: an L1
/// voxel weighs as many 1:1 FoV voxels as it covers.
fn noise_study(
    net: &SlcfNet,
    cfg: &slcf_core::config::Config,
    frames: &[PreparedFrame],
    dev: &Device,
    fq: &FakeQuant,
) {
    let c = cfg.classes as usize;
    let g = cfg.grid(0);
    let s = cfg.grid_scale(0);
    let float = logits(net, cfg, frames, dev, None);
    let quant = logits(net, cfg, frames, dev, Some(fq));
    let sigmas = [0.05f32, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0];
    let margins = [0.05f32, 0.1, 0.25, 0.5, 1.0];
    let (mut weight, mut agree) = (0f64, 0f64);
    let (mut err2, mut errn, mut err_gap2) = (0f64, 0f64, 0f64);
    let mut noisy = vec![0f64; sigmas.len()];
    let mut below = vec![0f64; margins.len()];
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut gauss = move || {
        // xorshift64* and Box-Muller: a fixed, dependency-free noise source.
        let mut u = || {
            rng ^= rng >> 12;
            rng ^= rng << 25;
            rng ^= rng >> 27;
            ((rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        ((-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()) as f32
    };
    for ((f, q), fr) in float.iter().zip(&quant).zip(frames) {
        let mut share = vec![0f64; g.len()];
        for (i, &m) in fr.fov_full.iter().enumerate() {
            if m != 0 {
                let (x, y, z) = (i / (256 * 32), (i / 32) % 256, i % 32);
                share[((x / s) * g.y + y / s) * g.z + z / s] += 1.0;
            }
        }
        for (v, &w) in share.iter().enumerate() {
            let (lf, b1, b2) = top(f, c, v, |_| 0.0);
            if w == 0.0 || lf == 0 {
                continue;
            }
            weight += w;
            let (lq, _, _) = top(q, c, v, |_| 0.0);
            if lq == lf {
                agree += w;
            }
            let n = f.len() / c;
            for k in 0..c {
                let e = f64::from(q[k * n + v] - f[k * n + v]);
                err2 += w * e * e;
                errn += w;
            }
            // The error of the top-1 minus the runner-up logit: what flips a label.
            let (r, _, _) = top(f, c, v, |k| if k == lf { f32::NEG_INFINITY } else { 0.0 });
            let gap_err =
                f64::from(q[lf * n + v] - f[lf * n + v]) - f64::from(q[r * n + v] - f[r * n + v]);
            err_gap2 += w * gap_err * gap_err;
            for (m, b) in margins.iter().zip(below.iter_mut()) {
                if b1 - b2 < *m {
                    *b += w;
                }
            }
            for (sg, a) in sigmas.iter().zip(noisy.iter_mut()) {
                let (ln, _, _) = top(f, c, v, |_| sg * gauss());
                if ln == lf {
                    *a += w;
                }
            }
        }
    }
    let pct = |x: f64| 100.0 * x / weight.max(1.0);
    println!(
        "occupied-in-float FoV voxels: fake-quant agreement {:.2} %; its logit error: std {:.3} \
         per class logit, {:.3} on the top-1 minus runner-up gap",
        pct(agree),
        (err2 / errn.max(1.0)).sqrt(),
        (err_gap2 / weight.max(1.0)).sqrt()
    );
    for (m, b) in margins.iter().zip(&below) {
        println!("  float top-2 margin < {m:.2}: {:.2} % of them", pct(*b));
    }
    for (sg, a) in sigmas.iter().zip(&noisy) {
        println!(
            "  float logits + N(0, {sg:.2}^2) noise: agreement {:.2} %",
            pct(*a)
        );
    }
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
    if let Some(b) = flag("--act-bits") {
        fq = fq.with_act_bits(b.parse()?);
    }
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
    if args.iter().any(|a| a == "--noise") {
        noise_study(&net, &cfg, &frames, &dev, &fq);
        return Ok(());
    }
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
