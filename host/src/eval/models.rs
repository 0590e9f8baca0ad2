//! The models one evaluation runs: the f32 model as given, its f16 conversion (in memory) and
//! the int8 model (a file checked against the f32 model's configuration, or quantized on the
//! fly).

use std::path::Path;

use slcf_core::config::{Config, Precision, LAYERS};
use slcf_core::model::{ModelFile, TensorId};

use super::EvalError;
use crate::model_io::{AlignedModelBytes, LoadedModel, ModelIoError, ModelWriter, TensorData};

/// Reads `path` and checks it is an f32 model (the reference of every comparison).
///
/// An int8 or f16 file is [`EvalError::NotFloatModel`]: `--model` takes the float model, the
/// other precisions are derived from it (or given with `--int8`).
pub fn load_float(path: &Path) -> Result<LoadedModel, EvalError> {
    let m = LoadedModel::load(path)?;
    if m.file().precision() != Precision::F32 {
        return Err(EvalError::NotFloatModel {
            path: path.to_path_buf(),
            found: m.file().precision(),
        });
    }
    Ok(m)
}

/// Reads `path` as the int8 model of the f32 model `reference` (read from `reference_path`):
/// it must be an int8 file of the same configuration (every field but the precision).
pub fn load_int8(
    path: &Path,
    reference: &Config,
    reference_path: &Path,
) -> Result<LoadedModel, EvalError> {
    let m = LoadedModel::load(path)?;
    if m.file().precision() != Precision::Int8 {
        return Err(EvalError::NotInt8Model {
            path: path.to_path_buf(),
            found: m.file().precision(),
        });
    }
    let diff = config_differences(reference, m.file().config());
    if !diff.is_empty() {
        return Err(EvalError::ConfigMismatch {
            int8: path.to_path_buf(),
            model: reference_path.to_path_buf(),
            fields: diff,
        });
    }
    Ok(m)
}

/// Parses model bytes made in memory from the model at `source` (`what`: which conversion); a
/// failure is a bug of the conversion, reported as [`EvalError::Convert`].
pub fn in_memory(
    source: &Path,
    bytes: &[u8],
    what: &'static str,
) -> Result<LoadedModel, EvalError> {
    LoadedModel::from_bytes(source, AlignedModelBytes::from_slice(bytes)).map_err(|e| match e {
        ModelIoError::Parse { source, .. } => EvalError::Convert {
            what,
            why: format!("{source:?}"),
        },
        other => EvalError::from(other),
    })
}

/// The configuration fields (other than the precision) in which `a` and `b` differ, each as
/// `"field: A vs B"`; empty when the two describe the same network.
pub fn config_differences(a: &Config, b: &Config) -> Vec<String> {
    let mut d = Vec::new();
    let mut cmp = |name: &str, x: String, y: String| {
        if x != y {
            d.push(format!("{name}: {x} vs {y}"));
        }
    };
    cmp("img_div", a.img_div.to_string(), b.img_div.to_string());
    cmp("l1_scale", a.l1_scale.to_string(), b.l1_scale.to_string());
    cmp("enc", format!("{:?}", a.enc), format!("{:?}", b.enc));
    cmp("lat", a.lat.to_string(), b.lat.to_string());
    cmp("ch", format!("{:?}", a.ch), format!("{:?}", b.ch));
    cmp("classes", a.classes.to_string(), b.classes.to_string());
    // Bit patterns: the int8 tables were derived from exactly these values.
    cmp(
        "sigma_m",
        format!("{:?}", a.sigma_m),
        format!("{:?}", b.sigma_m),
    );
    cmp(
        "no_prior_weight",
        format!("{:?}", a.no_prior_weight),
        format!("{:?}", b.no_prior_weight),
    );
    cmp("init", format!("{:?}", a.init), format!("{:?}", b.init));
    d
}

/// The f16 model of an f32 model: every weight rounded to the nearest f16, biases and learned
/// initial states kept in f32 (as `TensorId::dtype_in(Precision::F16)` prescribes), the
/// configuration's precision set to `F16`. Returns the validated file bytes.
pub fn f16_model(model: &ModelFile<'_>) -> Result<Vec<u8>, EvalError> {
    let cfg = Config {
        precision: Precision::F16,
        ..*model.config()
    };
    let weights: Vec<(TensorId, Vec<half::f16>)> = LAYERS
        .iter()
        .map(|&l| {
            let w = model
                .weights_f32(l)
                .iter()
                .map(|&x| half::f16::from_f32(x))
                .collect();
            (TensorId::Weight(l), w)
        })
        .collect();
    let mut w = ModelWriter::new(cfg, None);
    for (id, v) in &weights {
        w.add(*id, TensorData::F16(v));
    }
    for &l in &LAYERS {
        w.add(TensorId::Bias(l), TensorData::F32(model.bias_f32(l)));
    }
    w.add(TensorId::H1Init, TensorData::F32(model.init_f32(0)));
    w.add(TensorId::H2Init, TensorData::F32(model.init_f32(1)));
    w.finish().map_err(|e| EvalError::Convert {
        what: "f16 model",
        why: e.to_string(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::synth::random_f32_model;
    use slcf_core::config::{InitState, SLCF_T};

    #[test]
    fn f16_model_rounds_weights_and_keeps_the_rest() {
        let bytes = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 3).unwrap());
        let m = ModelFile::parse(bytes.as_bytes()).unwrap();
        let h = AlignedModelBytes::from_slice(&f16_model(&m).unwrap());
        let hm = ModelFile::parse(h.as_bytes()).unwrap();
        assert_eq!(hm.precision(), Precision::F16);
        assert!(config_differences(m.config(), hm.config()).is_empty());
        for l in LAYERS {
            let (a, b) = (m.weights_f32(l), hm.weights_f16(l));
            assert_eq!(a.len(), b.len());
            assert!(a.iter().zip(b).all(|(x, y)| half::f16::from_f32(*x) == *y));
            assert_eq!(m.bias_f32(l), hm.bias_f32(l));
        }
        assert_eq!(m.init_f32(0), hm.init_f32(0));
        assert_eq!(m.init_f32(1), hm.init_f32(1));
    }

    #[test]
    fn differences_name_the_fields() {
        let a = Config {
            precision: Precision::F32,
            ..SLCF_T
        };
        let b = Config {
            precision: Precision::Int8,
            ..SLCF_T
        };
        assert!(config_differences(&a, &b).is_empty());
        let c = Config {
            init: InitState::Full,
            sigma_m: 2.0,
            ..b
        };
        let d = config_differences(&a, &c);
        assert_eq!(
            d,
            vec![
                "sigma_m: 3.2 vs 2.0".to_string(),
                "init: PerChannel vs Full".to_string()
            ]
        );
    }
}
