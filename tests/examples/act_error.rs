//! Study: the structure of the int8 activation error. Runs the f32 engine of a float model and
//! the int8 engine of its int8 file (an equalized file's `L.eq` divided out) over a sequence,
//! and prints per activation and channel the mean and RMS of (dequantized int8 - f32): a mean
//! close to the RMS is a systematic error a bias correction could remove. Give the float model
//! the int8 file was quantized from before any equalization (its `L.eq` factors are divided
//! out); set `CHANNELS=1` for the per-channel figures.
//!
//! ```sh
//! cargo run --release -p slcf-tests --example act_error -- F32 INT8 [SEQ] [FRAMES]
//! ```

use slcf_core::config::LayerId;
use slcf_core::graph::{ActView, Engine, Probe};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::load_aligned;
use slcf_host::quantize::producer;

type Error = Box<dyn std::error::Error>;

/// Sum of errors, sum of squared errors, count: of one channel.
type Sums = (f64, f64, f64);

/// The last report of every activation in a frame, dequantized.
#[derive(Default)]
struct Last(Vec<(ActId, Vec<f32>)>);

impl Probe for Last {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        let v: Vec<f32> = match view {
            ActView::F32(v) => v.to_vec(),
            ActView::I8 {
                q,
                scale,
                zero_point,
            } => q
                .iter()
                .map(|&x| scale * (i32::from(x) - zero_point) as f32)
                .collect(),
        };
        self.0.retain(|(a, _)| *a != id);
        self.0.push((id, v));
    }
}

fn main() -> Result<(), Error> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let root = slcf_tests::kitti_root().ok_or("kitti-mini not found")?;
    let (fp, qp) = (a.first().ok_or("F32 model")?, a.get(1).ok_or("INT8 model")?);
    let seq = a.get(2).map(String::as_str).unwrap_or("09");
    let n: usize = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let (fb, qb) = (load_aligned(fp.as_ref())?, load_aligned(qp.as_ref())?);
    let fm = ModelFile::parse(fb.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let qm = ModelFile::parse(qb.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let data = Dataset::open(&root)?;
    let s = SequenceInputs::open(&data, seq)?;
    let (mut fa, mut qa) = (
        vec![0u8; arena_len(fm.config())],
        vec![0u8; arena_len(qm.config())],
    );
    let mut fe = Engine::new(&fm, &mut fa, &s.camera).map_err(|e| format!("{e:?}"))?;
    let mut qe = Engine::new(&qm, &mut qa, &s.camera).map_err(|e| format!("{e:?}"))?;
    // (sum err, sum err^2, count) per act and channel.
    let mut acc: Vec<(ActId, Vec<Sums>)> = Vec::new();
    let mut sig = [0f64; slcf_core::model::quant::NUM_ACTS];
    let mut tot = [0f64; slcf_core::model::quant::NUM_ACTS];
    let mut neg = [0f64; slcf_core::model::quant::NUM_ACTS];
    for (i, &f) in s.frames.iter().take(n).enumerate() {
        let fd = s.load(fm.config(), f)?;
        let (mut pf, mut pq) = (Last::default(), Last::default());
        fe.step_probed(&fd.inputs(i == 0), &mut pf)
            .map_err(|e| format!("{e:?}"))?;
        qe.step_probed(&fd.inputs(i == 0), &mut pq)
            .map_err(|e| format!("{e:?}"))?;
        for (id, vf) in &pf.0 {
            let Some(l) = producer(*id) else { continue };
            if l.index() < LayerId::E1.index() {
                continue; // the 2D encoder, laterals and GDP: not studied here
            }
            let Some((_, vq)) = pq.0.iter().find(|(a, _)| a == id) else {
                continue;
            };
            let c = qm.config().conv(l).cout;
            let eq = qm
                .equalization(l)
                .map(<[f32]>::to_vec)
                .unwrap_or(vec![1.0; c]);
            let plane = vf.len() / c;
            let slot = match acc.iter_mut().position(|(a, _)| a == id) {
                Some(p) => p,
                None => {
                    acc.push((*id, vec![(0.0, 0.0, 0.0); c]));
                    acc.len() - 1
                }
            };
            for (k, (x, y)) in vf.iter().zip(vq).enumerate() {
                let ch = k / plane;
                let e = f64::from(*y) / f64::from(eq[ch]) - f64::from(*x);
                let t = &mut acc[slot].1[ch];
                t.0 += e;
                t.1 += e * e;
                t.2 += 1.0;
                sig[id.index()] += f64::from(*x).powi(2);
                tot[id.index()] += 1.0;
                if e < -0.0
                    && f64::from(*y) / f64::from(eq[ch])
                        < f64::from(*x) - 1e-3 * f64::from(*x).abs()
                    && (*x).abs() > 0.0
                {
                    neg[id.index()] += 1.0;
                }
            }
        }
    }
    println!("per channel: mean error / RMS error (original units), ratio |mean| / RMS");
    for (id, chans) in &acc {
        let parts: Vec<String> = chans
            .iter()
            .map(|(s, s2, n)| {
                let (m, r) = (s / n, (s2 / n).sqrt());
                format!("{:+.3}/{:.3}({:.2})", m, r, m.abs() / r.max(1e-12))
            })
            .collect();
        let (m, e2, n) = chans
            .iter()
            .fold((0.0, 0.0, 0.0), |a, c| (a.0 + c.0, a.1 + c.1, a.2 + c.2));
        let k = id.index();
        println!(
            "{:<4} signal RMS {:.3} error RMS {:.3} mean {:+.3} (SQNR {:.1} dB) int8 below f32 on {:.1} %",
            id.name(),
            (sig[k] / tot[k]).sqrt(),
            (e2 / n).sqrt(),
            m / n,
            10.0 * (sig[k] / e2).log10(),
            100.0 * neg[k] / tot[k]
        );
        if std::env::var_os("CHANNELS").is_some() {
            println!("{:<4} {}", id.name(), parts.join(" "));
        }
    }
    Ok(())
}
