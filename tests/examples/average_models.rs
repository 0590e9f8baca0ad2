//! Weight averaging (stochastic weight averaging, Izmailov et al. 2018): writes the f32 model
//! whose every tensor (conv weights and biases, initial states) is the mean of the same tensor
//! in the given f32 models of one configuration, e.g. the checkpoints of the last few hundred
//! steps of a run. The GDP table is copied from the first.
//!
//! ```sh
//! cargo run --release -p slcf-tests --example average_models -- OUT.slcf A.slcf B.slcf ...
//! ```

use std::path::PathBuf;

use slcf_core::config::Precision;
use slcf_core::model::{required_tensors, ModelFile, TensorId};
use slcf_host::model_io::{load_aligned, ModelWriter, TensorData};

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let args: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    let (out, inputs) = args
        .split_first()
        .ok_or("usage: OUT.slcf A.slcf B.slcf ...")?;
    if inputs.is_empty() {
        return Err("no input models".into());
    }
    let bytes: Vec<_> = inputs
        .iter()
        .map(|p| load_aligned(p))
        .collect::<Result<_, _>>()?;
    let models: Vec<ModelFile<'_>> = bytes
        .iter()
        .map(|b| ModelFile::parse(b.as_bytes()).map_err(|e| format!("{e:?}")))
        .collect::<Result<_, _>>()?;
    let cfg = *models[0].config();
    if cfg.precision != Precision::F32 {
        return Err(format!("{}: not an f32 model", inputs[0].display()).into());
    }
    for (m, p) in models.iter().zip(inputs) {
        if *m.config() != cfg {
            return Err(format!("{}: another configuration", p.display()).into());
        }
    }
    let get = |m: &ModelFile<'_>, id: TensorId| -> Option<Vec<f32>> {
        Some(match id {
            TensorId::Weight(l) => m.weights_f32(l).to_vec(),
            TensorId::Bias(l) => m.bias_f32(l).to_vec(),
            TensorId::H1Init => m.init_f32(0).to_vec(),
            TensorId::H2Init => m.init_f32(1).to_vec(),
            _ => return None,
        })
    };
    let n = models.len() as f64;
    let mut owned = Vec::new();
    for id in required_tensors(Precision::F32) {
        let Some(first) = get(&models[0], id) else {
            continue;
        };
        let mut sum: Vec<f64> = first.iter().map(|&x| f64::from(x)).collect();
        for m in &models[1..] {
            for (s, x) in sum.iter_mut().zip(get(m, id).unwrap_or_default()) {
                *s += f64::from(x);
            }
        }
        owned.push((
            id,
            sum.into_iter()
                .map(|s| (s / n) as f32)
                .collect::<Vec<f32>>(),
        ));
    }
    let lut = models[0].lut().to_vec();
    let mut w = ModelWriter::new(cfg, None);
    for (id, v) in &owned {
        w.add(*id, TensorData::F32(v));
    }
    if required_tensors(Precision::F32).any(|id| id == TensorId::GdpLut) {
        w.add(TensorId::GdpLut, TensorData::U16(&lut));
    }
    let file = w.finish().map_err(|e| format!("{e:?}"))?;
    std::fs::write(out, file)?;
    println!("wrote {} (mean of {} models)", out.display(), inputs.len());
    Ok(())
}
