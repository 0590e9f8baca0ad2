//! Quantization study: how much of the int8-vs-f32 label disagreement do the int8 *weights*
//! cause on their own? Builds f32 models whose conv weights are rounded to the int8 grid the
//! quantizer uses (per output channel, symmetric, `max |w| / 127`), for every layer and for
//! one layer at a time, runs them through the core f32 engine on a validation sequence and
//! prints their label agreement with the unmodified f32 model (L1 grid, all voxels and voxels
//! the f32 model calls occupied). The full int8 figures come from `quant_sweep` / `slcf eval`.
//!
//! With `--optimize` it also tries a data-aware rounding of the 3D conv weights (the OBQ /
//! AdaRound objective, solved greedily): per layer, the second moments `C = E[p p^T]` of the
//! layer's f32 input patches on the calibration sequences, then per output channel the
//! rounding (each weight to the grid point below or above) that minimizes the output error
//! `d^T C d` (`d` = rounded - float weights), by coordinate descent from nearest rounding.
//!
//! ```sh
//! cargo run --release -p slcf-tests --example quant_blame -- [MODEL] [VAL_SEQ] [--optimize]
//! ```

use std::path::PathBuf;

use slcf_core::config::{LayerId, Precision, LAYERS};
use slcf_core::graph::Engine;
use slcf_core::model::{required_tensors, ModelFile, TensorId};
use slcf_core::plan::arena_len;
use slcf_host::frames::{FrameData, SequenceInputs};
use slcf_host::kitti::Dataset;
use slcf_host::model_io::{load_aligned, AlignedModelBytes, ModelWriter, TensorData};

/// Any error of the study, printed by `main`.
type Error = Box<dyn std::error::Error>;

/// `w` rounded per output channel to the symmetric int8 grid of the quantizer.
fn fake_quant(w: &[f32], per: usize) -> Vec<f32> {
    w.chunks(per.max(1))
        .flat_map(|c| {
            let maxabs = c.iter().fold(0f32, |m, &x| m.max(x.abs()));
            let s = if maxabs > 0.0 {
                f64::from(maxabs) / 127.0
            } else {
                1.0
            };
            c.iter()
                .map(move |&x| ((f64::from(x) / s).round().clamp(-127.0, 127.0) * s) as f32)
        })
        .collect()
}

/// The f32 model with the weights of `layers` rounded to the int8 grid (`custom`: weights
/// already rounded by the optimizer, used instead for their layers).
fn rounded(
    model: &ModelFile<'_>,
    layers: &[LayerId],
    custom: &[(LayerId, Vec<f32>)],
) -> Result<AlignedModelBytes, Error> {
    let cfg = *model.config();
    let owned: Vec<(TensorId, Vec<f32>)> = required_tensors(Precision::F32)
        .filter_map(|id| {
            let v: Vec<f32> = match id {
                TensorId::Weight(l) if custom.iter().any(|(c, _)| *c == l) => custom
                    .iter()
                    .find(|(c, _)| *c == l)
                    .map(|(_, w)| w.clone())
                    .unwrap_or_default(),
                TensorId::Weight(l) if layers.contains(&l) => {
                    fake_quant(model.weights_f32(l), cfg.conv(l).weights_per_out())
                }
                TensorId::Weight(l) => model.weights_f32(l).to_vec(),
                TensorId::Bias(l) => model.bias_f32(l).to_vec(),
                TensorId::H1Init => model.init_f32(0).to_vec(),
                TensorId::H2Init => model.init_f32(1).to_vec(),
                _ => return None,
            };
            Some((id, v))
        })
        .collect();
    let lut = model.lut().to_vec();
    let mut w = ModelWriter::new(cfg, None);
    for (id, v) in &owned {
        w.add(*id, TensorData::F32(v));
    }
    if required_tensors(Precision::F32).any(|id| id == TensorId::GdpLut) {
        w.add(TensorId::GdpLut, TensorData::U16(&lut));
    }
    Ok(AlignedModelBytes::from_slice(
        &w.finish().map_err(|e| format!("{e:?}"))?,
    ))
}

/// L1 labels of every frame, state carried.
fn labels(
    m: &ModelFile<'_>,
    seq: &SequenceInputs,
    frames: &[FrameData],
) -> Result<Vec<Vec<u8>>, Error> {
    let mut arena = vec![0u8; arena_len(m.config())];
    let mut e = Engine::new(m, &mut arena, &seq.camera).map_err(|e| format!("{e:?}"))?;
    let mut out = Vec::new();
    for (i, fd) in frames.iter().enumerate() {
        out.push(
            e.step(&fd.inputs(i == 0))
                .map_err(|e| format!("{e:?}"))?
                .to_vec(),
        );
    }
    Ok(out)
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = slcf_tests::kitti_root().ok_or("kitti-mini not found")?;
    let path = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("models/slcf-s.f32.slcf"),
    );
    let val = args.get(1).map(String::as_str).unwrap_or("09");
    let data = Dataset::open(&root)?;
    let bytes = load_aligned(&path)?;
    let model = ModelFile::parse(bytes.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let seq = SequenceInputs::open(&data, val)?;
    let frames: Vec<_> = seq
        .frames
        .iter()
        .map(|&f| seq.load(model.config(), f))
        .collect::<Result<_, _>>()?;
    let want = labels(&model, &seq, &frames)?;
    if args.iter().any(|a| a == "--optimize") {
        return optimize(&model, &data, &seq, &frames, &want);
    }
    let mut variants: Vec<(String, Vec<LayerId>)> = vec![("all layers".into(), LAYERS.to_vec())];
    variants.extend(LAYERS.iter().map(|&l| (l.name().to_string(), vec![l])));
    println!("int8-rounded weights, f32 activations: agreement with f32 on sequence {val} (L1)");
    println!("{:<12} {:>9} {:>9}", "rounded", "all %", "occ. %");
    for (name, layers) in variants {
        let b = rounded(&model, &layers, &[])?;
        let m = ModelFile::parse(b.as_bytes()).map_err(|e| format!("{e:?}"))?;
        let got = labels(&m, &seq, &frames)?;
        let (all, occ) = agree(&got, &want);
        println!("{name:<12} {all:>9.2} {occ:>9.2}");
    }
    Ok(())
}

/// `(all, occupied)` label agreement in %.
fn agree(got: &[Vec<u8>], want: &[Vec<u8>]) -> (f64, f64) {
    let (mut same, mut n, mut same_occ, mut n_occ) = (0u64, 0u64, 0u64, 0u64);
    for (g, w) in got.iter().zip(want) {
        for (&a, &b) in g.iter().zip(w) {
            n += 1;
            same += u64::from(a == b);
            if b != 0 {
                n_occ += 1;
                same_occ += u64::from(a == b);
            }
        }
    }
    (
        100.0 * same as f64 / n.max(1) as f64,
        100.0 * same_occ as f64 / n_occ.max(1) as f64,
    )
}

/// The 3D convs the optimizer rounds, with the activation each reads.
const CONVS: [LayerId; 8] = {
    let [e1, d1, e2, d2, e3, u3] = slcf_core::graph::ENCODER;
    [e1, d1, e2, d2, e3, u3, LayerId::U2, LayerId::Hd]
};

/// Keeps, per frame, the f32 input of every conv of [`CONVS`] (E1/E2: their first report, the
/// conv outputs; H1/H2: their last, the fused hidden states).
#[derive(Default)]
struct Inputs(Vec<Option<Vec<f32>>>);

impl slcf_core::graph::Probe for Inputs {
    fn act(&mut self, id: slcf_core::model::ActId, view: slcf_core::graph::ActView<'_>) {
        use slcf_core::model::ActId;
        let slcf_core::graph::ActView::F32(v) = view else {
            return;
        };
        if self.0.len() <= id.index() {
            self.0.resize(id.index() + 1, None);
        }
        let first_only = matches!(id, ActId::E1 | ActId::E2);
        if let Some(slot) = self.0.get_mut(id.index()) {
            if !(first_only && slot.is_some()) {
                *slot = Some(v.to_vec());
            }
        }
    }
}

fn optimize(
    model: &ModelFile<'_>,
    data: &Dataset,
    seq: &SequenceInputs,
    frames: &[FrameData],
    want: &[Vec<u8>],
) -> Result<(), Error> {
    use slcf_core::config::conv_out;
    let cfg = *model.config();
    let t0 = std::time::Instant::now();
    // Second moments of the input patches, per layer (upper triangle filled at the end).
    let mut cs: Vec<Vec<f64>> = CONVS
        .iter()
        .map(|&l| {
            let k = cfg.conv(l).weights_per_out();
            vec![0f64; k * k]
        })
        .collect();
    let mut rng = 0x1234_5678_9abc_def0u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let samples = 400;
    for s in ["00", "02", "03", "05", "07"] {
        let cal = SequenceInputs::open(data, s)?;
        let mut arena = vec![0u8; arena_len(&cfg)];
        let mut e = Engine::new(model, &mut arena, &cal.camera).map_err(|e| format!("{e:?}"))?;
        for (i, &f) in cal.frames.iter().enumerate() {
            let fd = cal.load(&cfg, f)?;
            let mut probe = Inputs::default();
            e.step_probed(&fd.inputs(i == 0), &mut probe)
                .map_err(|e| format!("{e:?}"))?;
            for (li, &l) in CONVS.iter().enumerate() {
                let spec = cfg.conv(l);
                let a_in = slcf_host::quantize::layer_acts(l).0;
                let Some(Some(x)) = probe.0.get(a_in.index()) else {
                    continue;
                };
                let vox = x.len() / spec.cin;
                let d = (0..3)
                    .map(|lv| cfg.grid(lv))
                    .find(|g| g.len() == vox)
                    .ok_or("input grid")?;
                let o = |n: usize| conv_out(n, spec.k, spec.stride, spec.pad, spec.dil);
                let (ox, oy, oz) = (o(d.x), o(d.y), o(d.z));
                let kk = spec.k * spec.k * spec.k;
                let kdim = spec.cin * kk;
                let c = &mut cs[li];
                let mut patch = vec![0f64; kdim];
                for _ in 0..samples {
                    let r = next();
                    let (px, py, pz) = (
                        (r % ox as u64) as usize,
                        ((r >> 20) % oy as u64) as usize,
                        ((r >> 40) % oz as u64) as usize,
                    );
                    let mut nz = false;
                    for ci in 0..spec.cin {
                        for kx in 0..spec.k {
                            for ky in 0..spec.k {
                                for kz in 0..spec.k {
                                    let at = |o: usize, k: usize, n: usize| {
                                        (o * spec.stride + k * spec.dil)
                                            .checked_sub(spec.pad)
                                            .filter(|&i| i < n)
                                    };
                                    let v =
                                        match (at(px, kx, d.x), at(py, ky, d.y), at(pz, kz, d.z)) {
                                            (Some(ix), Some(iy), Some(iz)) => f64::from(
                                                x[((ci * d.x + ix) * d.y + iy) * d.z + iz],
                                            ),
                                            _ => 0.0,
                                        };
                                    nz |= v != 0.0;
                                    patch[ci * kk + (kx * spec.k + ky) * spec.k + kz] = v;
                                }
                            }
                        }
                    }
                    if !nz {
                        continue;
                    }
                    for a in 0..kdim {
                        let pa = patch[a];
                        if pa == 0.0 {
                            continue;
                        }
                        let row = &mut c[a * kdim..(a + 1) * kdim];
                        for (b, cv) in row.iter_mut().enumerate().skip(a) {
                            *cv += pa * patch[b];
                        }
                    }
                }
            }
        }
    }
    eprintln!("moments in {:.0} s", t0.elapsed().as_secs_f64());
    // Greedy rounding per layer and channel.
    let mut custom: Vec<(LayerId, Vec<f32>)> = Vec::new();
    for (li, &l) in CONVS.iter().enumerate() {
        let spec = cfg.conv(l);
        let kdim = spec.weights_per_out();
        let c = &mut cs[li];
        for a in 0..kdim {
            for b in 0..a {
                c[a * kdim + b] = c[b * kdim + a];
            }
        }
        let w = model.weights_f32(l);
        let mut out = Vec::with_capacity(w.len());
        let (mut e0, mut e1) = (0f64, 0f64);
        for wc in w.chunks(kdim) {
            let maxabs = wc.iter().fold(0f32, |m, &x| m.max(x.abs()));
            let s = if maxabs > 0.0 {
                f64::from(maxabs) / 127.0
            } else {
                1.0
            };
            let mut q: Vec<f64> = wc
                .iter()
                .map(|&x| (f64::from(x) / s).round().clamp(-127.0, 127.0))
                .collect();
            let mut dl: Vec<f64> = q
                .iter()
                .zip(wc)
                .map(|(&qi, &x)| qi * s - f64::from(x))
                .collect();
            let mut cd: Vec<f64> = (0..kdim)
                .map(|i| (0..kdim).map(|j| c[i * kdim + j] * dl[j]).sum())
                .collect();
            let obj = |dl: &[f64], cd: &[f64]| dl.iter().zip(cd).map(|(a, b)| a * b).sum::<f64>();
            e0 += obj(&dl, &cd);
            for _pass in 0..4 {
                let mut changed = false;
                for i in 0..kdim {
                    // The other neighbouring grid point of w_i.
                    let step = if dl[i] > 0.0 { -1.0 } else { 1.0 };
                    let nq = q[i] + step;
                    if !(-127.0..=127.0).contains(&nq) {
                        continue;
                    }
                    let sd = step * s;
                    let gain = 2.0 * sd * cd[i] + sd * sd * c[i * kdim + i];
                    if gain < -1e-12 {
                        q[i] = nq;
                        dl[i] += sd;
                        for (j, v) in cd.iter_mut().enumerate() {
                            *v += sd * c[j * kdim + i];
                        }
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
            e1 += obj(&dl, &cd);
            out.extend(q.iter().map(|&qi| (qi * s) as f32));
        }
        eprintln!(
            "{}: output error of the rounding {:.3e} -> {:.3e} ({:.1} dB)",
            l.name(),
            e0,
            e1,
            10.0 * (e0 / e1.max(1e-30)).log10()
        );
        custom.push((l, out));
    }
    println!("int8-rounded weights (f32 activations) vs f32 on the validation sequence: all % / occupied %");
    let nearest = rounded(model, &LAYERS, &[])?;
    let m = ModelFile::parse(nearest.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let (a, o) = agree(&labels(&m, seq, frames)?, want);
    println!("nearest rounding, every layer:               {a:.2} / {o:.2}");
    let opt = rounded(model, &LAYERS, &custom)?;
    let m = ModelFile::parse(opt.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let (a, o) = agree(&labels(&m, seq, frames)?, want);
    println!("optimized rounding of the 3D convs, rest nearest: {a:.2} / {o:.2}");
    let only: Vec<LayerId> = CONVS.to_vec();
    let nearest3d = rounded(model, &only, &[])?;
    let m = ModelFile::parse(nearest3d.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let (a, o) = agree(&labels(&m, seq, frames)?, want);
    println!("nearest rounding of the 3D convs only:         {a:.2} / {o:.2}");
    let opt3d = rounded(model, &[], &custom)?;
    let m = ModelFile::parse(opt3d.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let (a, o) = agree(&labels(&m, seq, frames)?, want);
    println!("optimized rounding of the 3D convs only:       {a:.2} / {o:.2}");
    Ok(())
}
