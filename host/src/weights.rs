//! Weights in and out: float `.slcf` models to and from safetensors, the tensor format of
//! PyTorch (`safetensors.torch.save_file` / `load_file`) and most other training frameworks.
//!
//! `slcf export --format safetensors` and `slcf import --format safetensors` are thin wrappers
//! over [`export`] and [`import`]; the names, shapes and layouts are in `docs/weights.md`:
//!
//! - conv `L` (the `LayerId` name, `c0` .. `cls`): `L.weight` and `L.bias`, f32. 2D weights are
//!   PyTorch's `Conv2d` `[out, in, kh, kw]` over the image (rows, columns); 3D weights are
//!   `Conv3d` `[out, in, kd, kh, kw]` with the volume as NCDHW and `(D, H, W)` = the LiDAR grid
//!   axes `(x, y, z)` — the engine's own `[cout][cin][kx][ky][kz]`, so no element moves.
//! - the learned initial states `h1_init` `[ch0, X1, Y1, Z1]` and `h2_init` `[ch1, X2, Y2, Z2]`
//!   (`InitState::Full`), or `[c, 1, 1, 1]` (`InitState::PerChannel`, broadcast over the grid).
//! - the configuration as string metadata (`__metadata__`): [`META_FORMAT`] = `slcf`, the
//!   format version, the config name and every `Config` field, `sigma_m` (the GDP Gaussian
//!   width in metres) and `no_prior_weight` included.
//!
//! Import checks every tensor against the configuration named on the command line (`slcf-s`,
//! `slcf-t`), taking the GDP constants and the initial-state variant from the metadata when the
//! file has them; anything wrong is a typed [`ImportError`] naming the tensor or key. Export then
//! import of a float model gives the same file bytes (tensors are written in the trainer's
//! order: per layer weight and bias, then the two initial states).

use std::collections::HashMap;
use std::fmt::Write as _;

use safetensors::tensor::{Dtype as StDtype, SafeTensorError, SafeTensors, TensorView};
use slcf_core::config::{Config, ConfigError, InitState, Precision, LAYERS};
use slcf_core::model::writer::{ModelWriter, TensorData, WriteError};
use slcf_core::model::{ModelFile, TensorId};

/// Metadata key naming the format; its value is [`META_FORMAT`].
pub const KEY_FORMAT: &str = "format";
/// The value of [`KEY_FORMAT`] in files written by [`export`].
pub const META_FORMAT: &str = "slcf";
/// Metadata key of the version of this tensor layout; its value is [`LAYOUT_VERSION`].
pub const KEY_VERSION: &str = "format_version";
/// The version of the names, shapes and metadata described here.
pub const LAYOUT_VERSION: &str = "1";

/// Why a model could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Only float models carry weights another framework can train; int8 files are derived.
    #[error(
        "only float (f32 or f16) models can be exported; this one is {0:?} (export its f32 source)"
    )]
    NotFloat(Precision),
    /// The safetensors serializer failed.
    #[error("safetensors: {0}")]
    Serialize(String),
}

/// Why a safetensors file could not be imported. Every variant names the tensor or metadata
/// key at fault where there is one.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ImportError {
    /// Not a readable safetensors file (too short, header length or JSON invalid, data shorter
    /// than the header declares, ...).
    #[error("not a valid safetensors file: {reason}")]
    Format {
        /// The safetensors parser's reason.
        reason: String,
    },
    /// The file ends inside a tensor's data (a cut-short download or copy).
    #[error("tensor {tensor}: data cut short, the file needs {needed} data bytes, has {got}")]
    Truncated {
        /// The first tensor whose data is not all in the file.
        tensor: String,
        /// Data bytes the header declares (the largest end offset).
        needed: usize,
        /// Data bytes present after the header.
        got: usize,
    },
    /// The data offsets of a tensor are invalid (overlapping, out of order, or past the end).
    #[error("tensor {tensor}: invalid data offsets")]
    Offsets {
        /// The tensor.
        tensor: String,
    },
    /// A tensor the configuration needs is not in the file.
    #[error("tensor {tensor} is missing (shape {expected:?})")]
    Missing {
        /// The tensor.
        tensor: String,
        /// The shape it must have.
        expected: Vec<usize>,
    },
    /// A tensor that this network does not have (a typo, or another architecture's state).
    #[error("tensor {tensor} is not a parameter of this network")]
    Unknown {
        /// The tensor.
        tensor: String,
    },
    /// A tensor is not f32.
    #[error("tensor {tensor}: dtype {got}, expected F32 (convert with .float())")]
    Dtype {
        /// The tensor.
        tensor: String,
        /// Its dtype as safetensors names it.
        got: String,
    },
    /// A tensor does not have the configuration's shape.
    #[error("tensor {tensor}: shape {got:?}, expected {expected:?}")]
    Shape {
        /// The tensor.
        tensor: String,
        /// The shape the configuration requires.
        expected: Vec<usize>,
        /// The shape in the file.
        got: Vec<usize>,
    },
    /// A tensor holds a NaN or an infinity.
    #[error("tensor {tensor}: element {index} is not finite")]
    NonFinite {
        /// The tensor.
        tensor: String,
        /// Flat index of the first such element.
        index: usize,
    },
    /// A metadata value does not parse, is of another format version, or contradicts the
    /// configuration named on the command line.
    #[error("metadata {key} = {got:?}: {why}")]
    Metadata {
        /// The metadata key.
        key: String,
        /// Its value in the file.
        got: String,
        /// What was expected.
        why: String,
    },
    /// The configuration with the file's GDP constants does not validate.
    #[error("configuration: {0:?}")]
    Config(ConfigError),
    /// The `.slcf` writer rejected the model.
    #[error("writing the model: {0}")]
    Write(WriteError),
}

/// The safetensors name of a float model's tensor (`e1.weight`, `c0.bias`, `h1_init`).
pub fn tensor_name(id: TensorId) -> Option<String> {
    match id {
        TensorId::Weight(l) => Some(format!("{}.weight", l.name())),
        TensorId::Bias(l) => Some(format!("{}.bias", l.name())),
        TensorId::H1Init => Some("h1_init".into()),
        TensorId::H2Init => Some("h2_init".into()),
        _ => None,
    }
}

/// The PyTorch shape of a float model's tensor under `cfg` (see the module docs).
pub fn torch_shape(cfg: &Config, id: TensorId) -> Vec<usize> {
    let init = |level: usize| {
        let c = usize::from(cfg.ch[level]);
        match cfg.init {
            InitState::Full => {
                let g = cfg.grid(level);
                vec![c, g.x, g.y, g.z]
            }
            InitState::PerChannel => vec![c, 1, 1, 1],
        }
    };
    match id {
        TensorId::Weight(l) => {
            let s = cfg.conv(l);
            let mut v = vec![s.cout, s.cin];
            v.extend(std::iter::repeat_n(s.k, usize::from(s.dims)));
            v
        }
        TensorId::Bias(l) => vec![cfg.conv(l).cout],
        TensorId::H1Init => init(0),
        TensorId::H2Init => init(1),
        TensorId::Mult(l) | TensorId::Shift(l) | TensorId::Equalization(l) => {
            vec![cfg.conv(l).cout]
        }
        TensorId::GdpLut => Vec::new(),
    }
}

/// The tensors of a float model in file order (the trainer's): per layer weight and bias, then
/// `h1_init`, `h2_init`.
pub fn float_tensors() -> impl Iterator<Item = TensorId> {
    LAYERS
        .into_iter()
        .flat_map(|l| [TensorId::Weight(l), TensorId::Bias(l)])
        .chain([TensorId::H1Init, TensorId::H2Init])
}

fn join<T: std::fmt::Display>(v: &[T]) -> String {
    let mut s = String::new();
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        let _ = write!(s, "{x}");
    }
    s
}

fn init_name(i: InitState) -> &'static str {
    match i {
        InitState::Full => "full",
        InitState::PerChannel => "per_channel",
    }
}

/// The metadata [`export`] writes for `cfg` (`name`: the configuration's CLI name or `custom`).
pub fn metadata(cfg: &Config) -> HashMap<String, String> {
    let name = if cfg.runs_on(&Config {
        precision: cfg.precision,
        ..slcf_core::config::SLCF_S
    }) {
        "slcf-s"
    } else if cfg.runs_on(&Config {
        precision: cfg.precision,
        ..slcf_core::config::SLCF_T
    }) {
        "slcf-t"
    } else {
        "custom"
    };
    let kv = [
        (KEY_FORMAT, META_FORMAT.to_string()),
        (KEY_VERSION, LAYOUT_VERSION.to_string()),
        ("config", name.to_string()),
        ("img_div", cfg.img_div.to_string()),
        ("l1_scale", cfg.l1_scale.to_string()),
        ("enc", join(&cfg.enc)),
        ("lat", cfg.lat.to_string()),
        ("ch", join(&cfg.ch)),
        ("classes", cfg.classes.to_string()),
        ("sigma_m", cfg.sigma_m.to_string()),
        ("no_prior_weight", cfg.no_prior_weight.to_string()),
        ("init", init_name(cfg.init).to_string()),
        (
            "layout",
            "conv2d [out,in,kh,kw] over image (row,col); conv3d [out,in,kd,kh,kw], volumes NCDHW \
             with (D,H,W) = LiDAR grid (x,y,z); h*_init [c,X,Y,Z] or [c,1,1,1]"
                .to_string(),
        ),
    ];
    kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

/// Serializes a float model (f32, or f16 widened to f32) as safetensors bytes.
pub fn export(model: &ModelFile<'_>) -> Result<Vec<u8>, ExportError> {
    let cfg = *model.config();
    if cfg.precision == Precision::Int8 {
        return Err(ExportError::NotFloat(cfg.precision));
    }
    let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for id in float_tensors() {
        let values: Vec<f32> = match id {
            TensorId::Weight(l) if cfg.precision == Precision::F16 => {
                model.weights_f16(l).iter().map(|h| h.to_f32()).collect()
            }
            TensorId::Weight(l) => model.weights_f32(l).to_vec(),
            TensorId::Bias(l) => model.bias_f32(l).to_vec(),
            TensorId::H1Init => model.init_f32(0).to_vec(),
            _ => model.init_f32(1).to_vec(),
        };
        let name = tensor_name(id).unwrap_or_default();
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        data.push((name, torch_shape(&cfg, id), bytes));
    }
    let views = data
        .iter()
        .map(|(n, s, b)| {
            TensorView::new(StDtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| ExportError::Serialize(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, Some(metadata(&cfg)))
        .map_err(|e| ExportError::Serialize(e.to_string()))
}

fn meta_err(key: &str, got: &str, why: impl Into<String>) -> ImportError {
    ImportError::Metadata {
        key: key.into(),
        got: got.into(),
        why: why.into(),
    }
}

/// Applies the file's metadata to `base` (the configuration named on the command line): shape
/// keys must agree with it, the GDP constants and the init variant are taken from the file.
fn apply_metadata(base: &Config, meta: &HashMap<String, String>) -> Result<Config, ImportError> {
    let mut cfg = *base;
    if let Some(v) = meta.get(KEY_FORMAT) {
        if v != META_FORMAT {
            return Err(meta_err(KEY_FORMAT, v, format!("expected {META_FORMAT:?}")));
        }
    }
    if let Some(v) = meta.get(KEY_VERSION) {
        if v != LAYOUT_VERSION {
            return Err(meta_err(
                KEY_VERSION,
                v,
                format!("this slcf reads version {LAYOUT_VERSION}"),
            ));
        }
    }
    let expect = |key: &str, want: String| -> Result<(), ImportError> {
        match meta.get(key) {
            Some(v) if v.split(',').map(str::trim).ne(want.split(',')) => Err(meta_err(
                key,
                v,
                format!("the configuration given on the command line has {want}"),
            )),
            _ => Ok(()),
        }
    };
    expect("img_div", base.img_div.to_string())?;
    expect("l1_scale", base.l1_scale.to_string())?;
    expect("enc", join(&base.enc))?;
    expect("lat", base.lat.to_string())?;
    expect("ch", join(&base.ch))?;
    expect("classes", base.classes.to_string())?;
    let float = |key: &str, dst: &mut f32| -> Result<(), ImportError> {
        if let Some(v) = meta.get(key) {
            *dst = v
                .trim()
                .parse::<f32>()
                .map_err(|_| meta_err(key, v, "not a number"))?;
        }
        Ok(())
    };
    float("sigma_m", &mut cfg.sigma_m)?;
    float("no_prior_weight", &mut cfg.no_prior_weight)?;
    if let Some(v) = meta.get("init") {
        cfg.init = match v.as_str() {
            "full" => InitState::Full,
            "per_channel" => InitState::PerChannel,
            _ => return Err(meta_err("init", v, "expected full or per_channel")),
        };
    }
    cfg.precision = Precision::F32;
    cfg.validate().map_err(ImportError::Config)?;
    Ok(cfg)
}

fn format_err(e: SafeTensorError) -> ImportError {
    match e {
        SafeTensorError::InvalidOffset(tensor) => ImportError::Offsets { tensor },
        e => ImportError::Format {
            reason: e.to_string(),
        },
    }
}

/// For a file whose header decodes but whose data is short: the first tensor (by data offset)
/// that ends past the end, with the declared and the present data lengths.
fn truncated_tensor(bytes: &[u8]) -> Option<ImportError> {
    let n = usize::try_from(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?)).ok()?;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(bytes.get(8..8usize.checked_add(n)?)?).ok()?;
    let got = bytes.len() - 8 - n;
    let mut spans: Vec<(u64, u64, &str)> = header
        .iter()
        .filter_map(|(k, v)| {
            let o = v.get("data_offsets")?.as_array()?;
            Some((o.first()?.as_u64()?, o.get(1)?.as_u64()?, k.as_str()))
        })
        .collect();
    spans.sort_unstable();
    let needed = spans.iter().map(|s| s.1).max()?;
    let (_, _, name) = spans.iter().find(|s| s.1 > got as u64)?;
    Some(ImportError::Truncated {
        tensor: (*name).to_string(),
        needed: usize::try_from(needed).ok()?,
        got,
    })
}

/// Reads safetensors bytes (PyTorch's `save_file`, or [`export`]) as an f32 `.slcf` model of
/// the configuration `base` (its precision is ignored; the GDP constants and init variant come
/// from the file's metadata when present). Returns the model file bytes.
pub fn import(bytes: &[u8], base: &Config) -> Result<Vec<u8>, ImportError> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| match e {
        SafeTensorError::MetadataIncompleteBuffer => {
            truncated_tensor(bytes).unwrap_or_else(|| format_err(e))
        }
        e => format_err(e),
    })?;
    let cfg = apply_metadata(base, meta.metadata().as_ref().unwrap_or(&HashMap::new()))?;
    let st = SafeTensors::deserialize(bytes).map_err(format_err)?;
    // Every tensor in the file must be one of ours.
    let ours: Vec<String> = float_tensors().filter_map(tensor_name).collect();
    let mut names = st.names();
    names.sort_unstable();
    if let Some(n) = names.iter().find(|n| !ours.iter().any(|o| o == *n)) {
        return Err(ImportError::Unknown {
            tensor: (*n).to_string(),
        });
    }
    let mut values: Vec<(TensorId, Vec<f32>)> = Vec::new();
    for id in float_tensors() {
        let name = tensor_name(id).unwrap_or_default();
        let expected = torch_shape(&cfg, id);
        let view = match st.tensor(&name) {
            Ok(v) => v,
            Err(SafeTensorError::TensorNotFound(_)) => {
                return Err(ImportError::Missing {
                    tensor: name,
                    expected,
                })
            }
            Err(e) => return Err(format_err(e)),
        };
        if view.dtype() != StDtype::F32 {
            return Err(ImportError::Dtype {
                tensor: name,
                got: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != expected.as_slice() {
            return Err(ImportError::Shape {
                tensor: name,
                expected,
                got: view.shape().to_vec(),
            });
        }
        let v: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(ImportError::NonFinite {
                tensor: name,
                index,
            });
        }
        values.push((id, v));
    }
    let mut w = ModelWriter::new(cfg, None);
    for (id, v) in &values {
        w.add(*id, TensorData::F32(v));
    }
    w.finish().map_err(ImportError::Write)
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::{SLCF_S, SLCF_T};
    use slcf_core::model::AlignedBytes;

    fn f32_cfg(c: Config) -> Config {
        Config {
            precision: Precision::F32,
            ..c
        }
    }

    #[test]
    fn shapes_cover_every_weight() {
        for cfg in [f32_cfg(SLCF_S), f32_cfg(SLCF_T)] {
            for id in float_tensors() {
                let n: usize = torch_shape(&cfg, id).iter().product();
                assert_eq!(Some(n), id.expected_len(&cfg), "{id}");
            }
        }
        assert_eq!(
            torch_shape(&SLCF_S, TensorId::Weight(LAYERS[0])),
            [16, 3, 3, 3]
        );
        assert_eq!(torch_shape(&SLCF_S, TensorId::H1Init), [8, 128, 128, 16]);
        assert_eq!(torch_shape(&SLCF_T, TensorId::H2Init), [8, 1, 1, 1]);
    }

    #[test]
    fn synthetic_round_trip_is_byte_identical() {
        for cfg in [f32_cfg(SLCF_T), f32_cfg(SLCF_S)] {
            let bytes = crate::synth::random_f32_model(&cfg, 7).unwrap();
            let a = AlignedBytes::from_slice(&bytes);
            let m = ModelFile::parse(&a).unwrap();
            let st = export(&m).unwrap();
            let back = import(&st, &cfg).unwrap();
            assert!(back == bytes, "round trip changed the file");
        }
    }
}
