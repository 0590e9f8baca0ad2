//! Export of a trained [`SlcfNet`] to the core's `.slcf` model file (f32 or f16), and loading a
//! float model file back into burn (for `slcf reference` and resuming from an exported model).

use std::path::Path;

use burn::module::Param;
use burn::tensor::{Device, Tensor, TensorData};
use slcf_core::config::{Config, LayerId, Precision, LAYERS};
use slcf_core::model::writer::{ModelWriter, TensorData as WData};
use slcf_core::model::TensorId;

use super::error::TrainError;
use super::net::SlcfNet;
use crate::model_io::LoadedModel;

/// Serializes the network as a `.slcf` file of `precision` (`F32` or `F16`).
pub fn to_slcf_bytes(net: &SlcfNet, cfg: &Config, precision: Precision) -> Result<Vec<u8>, String> {
    if precision == Precision::Int8 {
        return Err("int8 files are written by the quantizer, not the trainer".into());
    }
    let mut c = *cfg;
    c.precision = precision;
    let mut w = ModelWriter::new(c, None);
    let add = |w: &mut ModelWriter, id: TensorId, v: &[f32]| {
        if precision == Precision::F16 {
            let h: Vec<half::f16> = v.iter().map(|&x| half::f16::from_f32(x)).collect();
            w.add(id, WData::F16(&h));
        } else {
            w.add(id, WData::F32(v));
        }
    };
    for (name, _shape, values) in net.named_tensors() {
        let id = match name.as_str() {
            "h1.init" => TensorId::H1Init,
            "h2.init" => TensorId::H2Init,
            n => {
                let (layer, role) = n
                    .rsplit_once('.')
                    .ok_or_else(|| format!("bad tensor name {n}"))?;
                let l = LAYERS
                    .iter()
                    .copied()
                    .find(|l| l.name() == layer)
                    .ok_or_else(|| format!("unknown layer {layer}"))?;
                match role {
                    "w" => TensorId::Weight(l),
                    _ => TensorId::Bias(l),
                }
            }
        };
        // Biases and initial states stay f32 in float files (`TensorId::dtype_in`).
        if matches!(id, TensorId::Bias(_) | TensorId::H1Init | TensorId::H2Init) {
            w.add(id, WData::F32(&values));
        } else {
            add(&mut w, id, &values);
        }
    }
    w.finish().map_err(|e| e.to_string())
}

/// Writes the network to `path` as a `.slcf` file of `precision`.
pub fn export(
    net: &SlcfNet,
    cfg: &Config,
    precision: Precision,
    path: &Path,
) -> Result<(), TrainError> {
    let bytes = to_slcf_bytes(net, cfg, precision).map_err(|why| TrainError::Model {
        path: path.to_path_buf(),
        why,
    })?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| TrainError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    std::fs::write(path, bytes).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a float (`F32` or `F16`) `.slcf` file into a burn network; returns it and its config.
pub fn load_slcf(path: &Path, device: &Device) -> Result<(SlcfNet, Config), TrainError> {
    let bad = |why: String| TrainError::Model {
        path: path.to_path_buf(),
        why,
    };
    let loaded = LoadedModel::load(path)?;
    let file = loaded.file();
    let cfg = *file.config();
    let get = |l: LayerId| -> (Vec<f32>, Vec<f32>) {
        let w = match cfg.precision {
            Precision::F16 => file.weights_f16(l).iter().map(|h| h.to_f32()).collect(),
            _ => file.weights_f32(l).to_vec(),
        };
        (w, file.bias_f32(l).to_vec())
    };
    if cfg.precision == Precision::Int8 {
        return Err(bad(
            "an int8 file cannot be loaded into the float reference".into(),
        ));
    }
    let mut net = SlcfNet::new(&cfg, device);
    macro_rules! set {
        ($field:ident, $id:expr, $rank:literal) => {{
            let (w, b) = get($id);
            let spec = cfg.conv($id);
            let dims: [usize; $rank] = {
                let mut d = [spec.k; $rank];
                d[0] = spec.cout;
                d[1] = spec.cin;
                d
            };
            if w.len() != spec.weight_len() || b.len() != spec.cout {
                return Err(bad(format!("layer {} has the wrong length", $id.name())));
            }
            net.$field.weight =
                Param::from_tensor(Tensor::from_data(TensorData::new(w, dims), device));
            net.$field.bias =
                Param::from_tensor(Tensor::from_data(TensorData::new(b, [spec.cout]), device));
        }};
    }
    set!(c0, LayerId::C0, 4);
    set!(c1, LayerId::C1, 4);
    set!(c2, LayerId::C2, 4);
    set!(c3, LayerId::C3, 4);
    set!(lat1, LayerId::Lat1, 4);
    set!(lat2, LayerId::Lat2, 4);
    set!(lat3, LayerId::Lat3, 4);
    set!(e1, LayerId::E1, 5);
    set!(d1, LayerId::D1, 5);
    set!(e2, LayerId::E2, 5);
    set!(d2, LayerId::D2, 5);
    set!(e3, LayerId::E3, 5);
    set!(u3, LayerId::U3, 5);
    set!(f2, LayerId::F2, 5);
    set!(u2, LayerId::U2, 5);
    set!(f1, LayerId::F1, 5);
    set!(hd, LayerId::Hd, 5);
    set!(cls, LayerId::Cls, 5);
    for level in 0..2 {
        let v: Vec<f32> = file.init_f32(level).to_vec();
        let c = cfg.ch[level] as usize;
        if v.len() != cfg.init_len(level) {
            return Err(bad(format!(
                "h{}.init has {} values, expected {}",
                level + 1,
                v.len(),
                cfg.init_len(level)
            )));
        }
        let n = v.len() / c;
        let p = Param::from_tensor(Tensor::from_data(TensorData::new(v, [c, n]), device));
        if level == 0 {
            net.h1_init = p;
        } else {
            net.h2_init = p;
        }
    }
    Ok((net, cfg))
}
