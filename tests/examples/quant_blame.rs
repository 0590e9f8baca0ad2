//! Quantization study: how much of the int8-vs-f32 label disagreement do the int8 *weights*
//! cause on their own? Builds f32 models whose conv weights are rounded to the int8 grid the
//! quantizer uses (per output channel, symmetric, `max |w| / 127`), for every layer and for
//! one layer at a time, runs them through the core f32 engine on a validation sequence and
//! prints their label agreement with the unmodified f32 model (L1 grid, all voxels and voxels
//! the f32 model calls occupied). The full int8 figures come from `quant_sweep` / `slcf eval`.
//!
//! ```sh
//! cargo run --release -p slcf-tests --example quant_blame -- [MODEL] [VAL_SEQ]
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

/// The f32 model with the weights of `layers` rounded to the int8 grid.
fn rounded(model: &ModelFile<'_>, layers: &[LayerId]) -> Result<AlignedModelBytes, Error> {
    let cfg = *model.config();
    let owned: Vec<(TensorId, Vec<f32>)> = required_tensors(Precision::F32)
        .filter_map(|id| {
            let v: Vec<f32> = match id {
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
    let mut variants: Vec<(String, Vec<LayerId>)> = vec![("all layers".into(), LAYERS.to_vec())];
    variants.extend(LAYERS.iter().map(|&l| (l.name().to_string(), vec![l])));
    println!("int8-rounded weights, f32 activations: agreement with f32 on sequence {val} (L1)");
    println!("{:<12} {:>9} {:>9}", "rounded", "all %", "occ. %");
    for (name, layers) in variants {
        let b = rounded(&model, &layers)?;
        let m = ModelFile::parse(b.as_bytes()).map_err(|e| format!("{e:?}"))?;
        let got = labels(&m, &seq, &frames)?;
        let (mut same, mut n, mut same_occ, mut n_occ) = (0u64, 0u64, 0u64, 0u64);
        for (g, w) in got.iter().zip(&want) {
            for (&a, &b) in g.iter().zip(w) {
                n += 1;
                same += u64::from(a == b);
                if b != 0 {
                    n_occ += 1;
                    same_occ += u64::from(a == b);
                }
            }
        }
        println!(
            "{name:<12} {:>9.2} {:>9.2}",
            100.0 * same as f64 / n.max(1) as f64,
            100.0 * same_occ as f64 / n_occ.max(1) as f64
        );
    }
    Ok(())
}
