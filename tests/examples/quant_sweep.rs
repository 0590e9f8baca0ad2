//! Quantization study: calibrates a float model once, then builds the int8 model in memory for
//! each range-estimator variant and prints its int8-vs-f32 label agreement on a validation
//! sequence (L1 grid, all voxels and voxels the f32 engine calls occupied) and the SQNR of the
//! last activations. It ranks variants quickly; the figures of record come from `slcf eval`.
//!
//! ```sh
//! cargo run --release -p slcf-tests --example quant_sweep -- [MODEL] [VAL_SEQ] [VARIANT,...]
//! ```
//!
//! Variants (comma separated): `p99.99` (percentile), `minmax`, `mse`, and `mse+p99.99:h1/hd` style mixes (the
//! first estimator everywhere, the second on the named activations).

use std::path::PathBuf;

use slcf_core::graph::{ActView, Engine, Probe};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::{load_aligned, AlignedModelBytes};
use slcf_host::quantize::{act_range, calibrate, quantize_model_with, Estimator};

/// Records the f32 activations named in `want`, one Vec per frame.
#[derive(Default)]
struct Keep {
    want: Vec<ActId>,
    f32: Vec<(ActId, Vec<f32>)>,
    i8: Vec<(ActId, Vec<i8>)>,
}

impl Probe for Keep {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        if !self.want.contains(&id) {
            return;
        }
        match view {
            ActView::F32(v) => self.f32.push((id, v.to_vec())),
            ActView::I8 { q, .. } => self.i8.push((id, q.to_vec())),
        }
    }
}

fn parse_est(s: &str) -> Estimator {
    match s {
        "minmax" => Estimator::MinMax,
        "mse" => Estimator::Mse,
        p => Estimator::Percentile(
            p.trim_start_matches('p')
                .parse()
                .unwrap_or_else(|_| panic!("unknown estimator `{p}`")),
        ),
    }
}

/// What one pass over the validation sequence returns: labels per frame, the recorded
/// activations, and (float models) each voxel's f32 top-2 logit margin per frame.
type Run = (Vec<Vec<u8>>, Keep, Vec<Vec<f32>>, Vec<Vec<f32>>);

/// Any error of the study, printed by `main`.
type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = slcf_tests::kitti_root().ok_or("kitti-mini not found")?;
    let model_path = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("models/slcf-s.f32.slcf"),
    );
    let val = args.get(1).map(String::as_str).unwrap_or("09").to_string();
    let variants: Vec<String> = args
        .get(2)
        .map(String::as_str)
        .unwrap_or("p99.99,mse")
        .split(',')
        .map(str::to_string)
        .collect();
    let data = Dataset::open(&root)?;
    let bytes = load_aligned(&model_path)?;
    let model = ModelFile::parse(bytes.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let cfg = *model.config();
    let calib: Vec<String> = ["00", "02", "03", "05", "07"].map(String::from).to_vec();
    let t = std::time::Instant::now();
    let col = calibrate(&model, &data, &calib, None, |_, _| {})?;
    eprintln!("calibrated in {:.0} s", t.elapsed().as_secs_f64());

    let seq = SequenceInputs::open(&data, &val)?;
    let frames: Vec<_> = seq
        .frames
        .iter()
        .map(|&f| seq.load(&cfg, f))
        .collect::<Result<_, _>>()?;
    let watch = [
        ActId::E2,
        ActId::D2,
        ActId::E3,
        ActId::U3,
        ActId::U2,
        ActId::Hd,
    ];
    // Labels per frame, the probe, and (float models) the top-2 logit margin of every voxel.
    let run = |m: &ModelFile<'_>| -> Result<Run, Error> {
        let mut margins: Vec<Vec<f32>> = Vec::new();
        let mut logits: Vec<Vec<f32>> = Vec::new();
        let mut arena = vec![0u8; arena_len(m.config())];
        let mut eng = Engine::new(m, &mut arena, &seq.camera).map_err(|e| format!("{e:?}"))?;
        let mut keep = Keep {
            want: watch.to_vec(),
            ..Default::default()
        };
        let mut labels = Vec::new();
        for (i, fd) in frames.iter().enumerate() {
            eng.step_probed(&fd.inputs(i == 0), &mut keep)
                .map_err(|e| format!("{e:?}"))?;
            labels.push(eng.labels().to_vec());
            if m.config().precision == slcf_core::config::Precision::F32 {
                let c = m.config().conv(slcf_core::config::LayerId::Cls).cout;
                let n = eng.labels().len();
                let mut lg = vec![0f32; c * n];
                eng.logits_f32(&mut lg).map_err(|e| format!("{e:?}"))?;
                margins.push(
                    (0..n)
                        .map(|v| {
                            let (mut a, mut b) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
                            for k in 0..c {
                                let x = lg[k * n + v];
                                if x > a {
                                    (a, b) = (x, a);
                                } else if x > b {
                                    b = x;
                                }
                            }
                            a - b
                        })
                        .collect(),
                );
                logits.push(lg);
            }
        }
        Ok((labels, keep, margins, logits))
    };
    let (ref_labels, ref_keep, margins, ref_logits) = run(&model)?;
    for v in &variants {
        let (base, over) = match v.split_once('+') {
            Some((b, o)) => {
                let (e, names) = o.split_once(':').ok_or("mix needs `:acts`")?;
                (
                    b,
                    Some((parse_est(e), names.split('/').collect::<Vec<_>>())),
                )
            }
            None => (v.as_str(), None),
        };
        let base = parse_est(base);
        let file = quantize_model_with(&model, &col, |id, s| match &over {
            Some((e, names)) if names.contains(&id.name()) => act_range(s, *e),
            _ => act_range(s, base),
        })?;
        let qb = AlignedModelBytes::from_slice(&file);
        let qm = ModelFile::parse(qb.as_bytes()).map_err(|e| format!("{e:?}"))?;
        let q = *qm.quant().ok_or("no quant params")?;
        let (labels, keep, _, _) = run(&qm)?;
        // Per-class logit error of int8 (dequantized from hd through cls) against f32, over
        // the voxels f32 calls occupied: mean (systematic) and standard deviation.
        {
            use slcf_core::config::LayerId;
            let (w, b) = (qm.weights_i8(LayerId::Cls), qm.bias_i32(LayerId::Cls));
            let (m, sh) = (qm.mult(LayerId::Cls), qm.shift(LayerId::Cls));
            let s_log = q.act[ActId::Logits.index()].scale as f64;
            let zp = q.act[ActId::Hd.index()].zero_point;
            let cls = b.len();
            let cin = w.len() / cls.max(1);
            let mut sum = vec![0f64; cls];
            let mut sq = vec![0f64; cls];
            let mut n = 0u64;
            let hds = keep
                .i8
                .iter()
                .filter(|(i, _)| *i == ActId::Hd)
                .map(|(_, v)| v);
            for ((hd, lg), lab) in hds.zip(&ref_logits).zip(&ref_labels) {
                let vox = lab.len();
                for v in (0..vox).filter(|&v| lab[v] != 0) {
                    n += 1;
                    for c in 0..cls {
                        let mut acc = i64::from(b[c]);
                        for ci in 0..cin {
                            acc += i64::from(w[c * cin + ci])
                                * (i64::from(hd[ci * vox + v]) - i64::from(zp));
                        }
                        let real = acc as f64 * m[c] as f64 * (2f64).powi(-31 - sh[c]) * s_log;
                        let d = real - f64::from(lg[c * vox + v]);
                        sum[c] += d;
                        sq[c] += d * d;
                    }
                }
            }
            let mut line = String::new();
            for c in 0..cls {
                let mean = sum[c] / n.max(1) as f64;
                let sd = (sq[c] / n.max(1) as f64 - mean * mean).max(0.0).sqrt();
                line += &format!(" {c}:{mean:+.2}/{sd:.2}");
            }
            println!("{:<28} logit error mean/sd (occupied):{line}", "");
        }
        let (mut same, mut all, mut occ_same, mut occ) = (0u64, 0u64, 0u64, 0u64);
        let mut per_frame = String::new();
        // Occupied (in f32) voxels and their disagreements by f32 top-2 margin.
        const BINS: [f32; 6] = [0.05, 0.1, 0.25, 0.5, 1.0, f32::INFINITY];
        let mut bins = [[0u64; 2]; BINS.len()];
        for ((a, b), mg) in ref_labels.iter().zip(&labels).zip(&margins) {
            for ((&x, &y), &m) in a.iter().zip(b).zip(mg) {
                if x != 0 {
                    let k = BINS.iter().position(|&t| m < t).unwrap_or(BINS.len() - 1);
                    bins[k][0] += 1;
                    bins[k][1] += u64::from(x != y);
                }
            }
        }
        let mut by_margin = String::new();
        let mut lo = 0.0;
        for (t, [n, d]) in BINS.iter().zip(bins) {
            by_margin += &format!(
                " [{lo}, {t}): {n} vox, {:.1} % differ;",
                100.0 * d as f64 / n.max(1) as f64
            );
            lo = *t;
        }
        for (a, b) in ref_labels.iter().zip(&labels) {
            let (o0, s0) = (occ, occ_same);
            for (&x, &y) in a.iter().zip(b) {
                all += 1;
                same += u64::from(x == y);
                if x != 0 {
                    occ += 1;
                    occ_same += u64::from(x == y);
                }
            }
            per_frame += &format!(
                " {:.1}",
                100.0 * (occ_same - s0) as f64 / (occ - o0).max(1) as f64
            );
        }
        let mut sq = String::new();
        for id in watch {
            let aq = q.act[id.index()];
            let (mut sig, mut noise) = (0f64, 0f64);
            let fs = ref_keep.f32.iter().filter(|(i, _)| *i == id);
            let is = keep.i8.iter().filter(|(i, _)| *i == id);
            for ((_, f), (_, i)) in fs.zip(is) {
                for (&x, &y) in f.iter().zip(i) {
                    let d = f64::from((y as i32 - aq.zero_point) as f32 * aq.scale - x);
                    sig += f64::from(x) * f64::from(x);
                    noise += d * d;
                }
            }
            sq += &format!(
                " {} {:.1}",
                id.name(),
                10.0 * (sig / noise.max(1e-30)).log10()
            );
        }
        println!(
            "{v:<28} all {:.2} % occupied {:.2} % | SQNR dB{sq}",
            100.0 * same as f64 / all.max(1) as f64,
            100.0 * occ_same as f64 / occ.max(1) as f64
        );
        println!("{:<28} occupied per frame:{per_frame}", "");
        println!("{:<28} occupied by f32 margin:{by_margin}", "");
    }
    Ok(())
}
